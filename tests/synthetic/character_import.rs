//! `facereel character import|validate|show` on glTF files the test writes
//! itself: a 72-vertex mesh with two morph targets, as .gltf with a base64
//! buffer, as .gltf with an external .bin, and as .glb (one target sparse);
//! and the bad inputs: a missing morph target, an out-of-range index, the
//! wrong number of indices, a broken file.

use crate::common;

use common::*;
use serde_json::{json, Value};
use std::path::Path;

const N: usize = 72;

fn b64(bytes: &[u8]) -> String {
    const A: &[u8] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::new();
    for c in bytes.chunks(3) {
        let n = (c[0] as u32) << 16
            | (*c.get(1).unwrap_or(&0) as u32) << 8
            | *c.get(2).unwrap_or(&0) as u32;
        for k in 0..4 {
            if k <= c.len() {
                s.push(A[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

fn f32s(v: &[[f32; 3]]) -> Vec<u8> {
    v.iter()
        .flat_map(|p| p.iter().flat_map(|x| x.to_le_bytes()))
        .collect()
}

/// Vertex i of the neutral mesh, in metres; jawOpen moves vertex i down by
/// i/10 mm, smile moves it right by i/20 mm (so every value is checkable).
fn neutral(i: usize) -> [f32; 3] {
    [i as f32 * 0.001, -(i as f32) * 0.0005, 0.01]
}

struct Mesh {
    json: Value,
    bin: Vec<u8>,
}

/// The mesh: POSITION, then two targets (the second sparse when `sparse`).
fn mesh(sparse: bool) -> Mesh {
    let pos: Vec<[f32; 3]> = (0..N).map(neutral).collect();
    let jaw: Vec<[f32; 3]> = (0..N).map(|i| [0.0, -(i as f32) * 1e-4, 0.0]).collect();
    let smile: Vec<[f32; 3]> = (0..N).map(|i| [i as f32 * 5e-5, 0.0, 0.0]).collect();
    let mut bin = f32s(&pos);
    bin.extend(f32s(&jaw));
    let mut views = vec![
        json!({"buffer": 0, "byteOffset": 0, "byteLength": N * 12}),
        json!({"buffer": 0, "byteOffset": N * 12, "byteLength": N * 12}),
    ];
    let mut accessors = vec![
        json!({"bufferView": 0, "componentType": 5126, "count": N, "type": "VEC3"}),
        json!({"bufferView": 1, "componentType": 5126, "count": N, "type": "VEC3"}),
    ];
    if sparse {
        // Only the vertices that move (all but 0), indices as u16.
        let idx: Vec<u8> = (1..N as u16).flat_map(|i| i.to_le_bytes()).collect();
        let vals = f32s(&smile[1..]);
        let at = bin.len();
        bin.extend(&idx);
        while !bin.len().is_multiple_of(4) {
            bin.push(0);
        }
        let at2 = bin.len();
        bin.extend(&vals);
        views.push(json!({"buffer": 0, "byteOffset": at, "byteLength": idx.len()}));
        views.push(json!({"buffer": 0, "byteOffset": at2, "byteLength": vals.len()}));
        accessors.push(json!({"componentType": 5126, "count": N, "type": "VEC3",
            "sparse": {"count": N - 1, "indices": {"bufferView": 2, "componentType": 5123}, "values": {"bufferView": 3}}}));
    } else {
        let at = bin.len();
        bin.extend(f32s(&smile));
        views.push(json!({"buffer": 0, "byteOffset": at, "byteLength": N * 12}));
        accessors.push(json!({"bufferView": 2, "componentType": 5126, "count": N, "type": "VEC3"}));
    }
    let json = json!({
        "asset": {"version": "2.0"},
        "buffers": [{"byteLength": bin.len()}],
        "bufferViews": views,
        "accessors": accessors,
        "meshes": [{"name": "head", "extras": {"targetNames": ["jawOpen", "mouthSmileLeft"]},
            "primitives": [{"attributes": {"POSITION": 0}, "targets": [{"POSITION": 1}, {"POSITION": 2}]}]}]
    });
    Mesh { json, bin }
}

fn write_gltf_base64(m: &Mesh, path: &Path) {
    let mut j = m.json.clone();
    j["buffers"][0]["uri"] = json!(format!(
        "data:application/octet-stream;base64,{}",
        b64(&m.bin)
    ));
    std::fs::write(path, serde_json::to_string(&j).unwrap()).unwrap();
}

fn write_gltf_bin(m: &Mesh, path: &Path) {
    let mut j = m.json.clone();
    j["buffers"][0]["uri"] = json!("head.bin");
    std::fs::write(path.with_file_name("head.bin"), &m.bin).unwrap();
    std::fs::write(path, serde_json::to_string(&j).unwrap()).unwrap();
}

fn write_glb(m: &Mesh, path: &Path) {
    let mut js = serde_json::to_vec(&m.json).unwrap();
    while !js.len().is_multiple_of(4) {
        js.push(b' ');
    }
    let mut bin = m.bin.clone();
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let total = 12 + 8 + js.len() + 8 + bin.len();
    let mut out = Vec::new();
    out.extend(b"glTF");
    out.extend(2u32.to_le_bytes());
    out.extend((total as u32).to_le_bytes());
    out.extend((js.len() as u32).to_le_bytes());
    out.extend(b"JSON");
    out.extend(&js);
    out.extend((bin.len() as u32).to_le_bytes());
    out.extend(b"BIN\0");
    out.extend(&bin);
    std::fs::write(path, out).unwrap();
}

/// Landmark k is vertex k + 2 (so vertex indices and landmark order differ).
fn indices(env: &Env, n: usize, shift: usize) -> String {
    let p = env.path(&format!("idx-{n}-{shift}.json"));
    let v: Vec<usize> = (0..n).map(|k| k + shift).collect();
    std::fs::write(&p, serde_json::to_string(&json!({"indices": v})).unwrap()).unwrap();
    p.to_str().unwrap().to_string()
}

fn check_imported(env: &Env, out: &str) {
    let c: Value = serde_json::from_str(&std::fs::read_to_string(out).unwrap()).unwrap();
    assert_eq!(c["units"], "mm");
    let names: Vec<&str> = c["blendshapes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["jawOpen", "mouthSmileLeft"]);
    for k in [0usize, 17, 67] {
        let v = k + 2;
        let p = &c["neutral"][k];
        let want = neutral(v).map(|x| x * 1000.0);
        for a in 0..3 {
            assert!(
                (p[a].as_f64().unwrap() - want[a] as f64).abs() < 1e-3,
                "neutral {k}: {p} vs {want:?}"
            );
        }
        let jaw = c["blendshapes"][0]["deltas"][k][1].as_f64().unwrap();
        assert!((jaw + v as f64 * 0.1).abs() < 1e-4, "jaw {k}: {jaw}");
        let smile = c["blendshapes"][1]["deltas"][k][0].as_f64().unwrap();
        assert!((smile - v as f64 * 0.05).abs() < 1e-4, "smile {k}: {smile}");
    }
    // The default Reasonable-Array pairs among these two targets: none.
    assert_eq!(c["disallowed"].as_array().unwrap().len(), 0);
    let v = env.json(&["character", "validate", out]);
    assert_eq!(v["valid"], true);
    assert_eq!(v["targets"], 2);
}

#[test]
fn import_reads_gltf_with_base64_external_bin_and_glb() {
    let env = Env::new();
    let idx = indices(&env, 68, 2);
    let plain = mesh(false);
    for (name, write) in [
        ("b64.gltf", write_gltf_base64 as fn(&Mesh, &Path)),
        ("ext.gltf", write_gltf_bin),
        ("head.glb", write_glb),
    ] {
        let p = env.path(name);
        write(&plain, &p);
        let out = env.path(&format!("{name}.json"));
        let s = env.ok(&[
            "character",
            "import",
            p.to_str().unwrap(),
            "--landmarks",
            &idx,
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(s.contains("2 targets"), "{s}");
        check_imported(&env, out.to_str().unwrap());
    }
    // A sparse morph target reads the same.
    let p = env.path("sparse.glb");
    write_glb(&mesh(true), &p);
    let out = env.path("sparse.json");
    env.ok(&[
        "character",
        "import",
        p.to_str().unwrap(),
        "--landmarks",
        &idx,
        "--out",
        out.to_str().unwrap(),
    ]);
    check_imported(&env, out.to_str().unwrap());
    // --blendshapes picks and orders targets; the imported file can drive synth.
    let set = env.path("set.json");
    std::fs::write(
        &set,
        r#"{"name":"two","blendshapes":["mouthSmileLeft","jawOpen"]}"#,
    )
    .unwrap();
    let ra = env.path("ra.json");
    std::fs::write(
        &ra,
        r#"{"name":"t","disallowed":[["mouthSmileLeft","jawOpen"]]}"#,
    )
    .unwrap();
    let out2 = env.path("picked.json");
    let b = env.path("b64.gltf");
    env.ok(&[
        "character",
        "import",
        b.to_str().unwrap(),
        "--landmarks",
        &idx,
        "--out",
        out2.to_str().unwrap(),
        "--blendshapes",
        set.to_str().unwrap(),
        "--reasonable",
        ra.to_str().unwrap(),
        "--name",
        "rig",
    ]);
    let s = env.json(&["character", "show", out2.to_str().unwrap()]);
    assert_eq!(s["name"], "rig");
    assert_eq!(s["blendshapes"][0]["name"], "mouthSmileLeft");
    assert_eq!(s["disallowed_pairs"], 1);
    // An existing --out is kept unless --force.
    let o = env.run(&[
        "character",
        "import",
        b.to_str().unwrap(),
        "--landmarks",
        &idx,
        "--out",
        out2.to_str().unwrap(),
    ]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--force"));
}

#[test]
fn import_errors_name_the_problem_and_write_nothing() {
    let env = Env::new();
    let p = env.path("head.gltf");
    write_gltf_base64(&mesh(false), &p);
    let p = p.to_str().unwrap();
    let out = env.path("c.json");
    let out_s = out.to_str().unwrap();
    let fail = |args: &[&str], want: &str| {
        let o = env.run(args);
        let err = String::from_utf8_lossy(&o.stderr).to_string();
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(err.contains(want), "{args:?}: {err}");
        assert!(!out.exists(), "{args:?} wrote a file");
    };
    let good = indices(&env, 68, 0);
    // Missing morph target.
    let set = env.path("set.json");
    std::fs::write(
        &set,
        r#"{"name":"x","blendshapes":["jawOpen","eyeBlinkLeft"]}"#,
    )
    .unwrap();
    fail(
        &[
            "character",
            "import",
            p,
            "--landmarks",
            &good,
            "--out",
            out_s,
            "--blendshapes",
            set.to_str().unwrap(),
        ],
        "morph target \"eyeBlinkLeft\" is missing",
    );
    // Out-of-range vertex, wrong count, not indices.
    fail(
        &[
            "character",
            "import",
            p,
            "--landmarks",
            &indices(&env, 68, 5),
            "--out",
            out_s,
        ],
        "landmark 67 is vertex 72, but mesh 0 (head) has 72 vertices",
    );
    fail(
        &[
            "character",
            "import",
            p,
            "--landmarks",
            &indices(&env, 60, 0),
            "--out",
            out_s,
        ],
        "lists 60 vertices; it needs one per iBUG landmark (68)",
    );
    let bad = env.path("bad-idx.json");
    std::fs::write(&bad, "[1, 2, -3]").unwrap();
    fail(
        &[
            "character",
            "import",
            p,
            "--landmarks",
            bad.to_str().unwrap(),
            "--out",
            out_s,
        ],
        "entry 2 is -3",
    );
    // A reasonable array naming a target the rig lacks.
    let ra = env.path("ra.json");
    std::fs::write(&ra, r#"{"name":"t","disallowed":[["jawOpen","jawLeft"]]}"#).unwrap();
    fail(
        &[
            "character",
            "import",
            p,
            "--landmarks",
            &good,
            "--out",
            out_s,
            "--reasonable",
            ra.to_str().unwrap(),
        ],
        "\"jawLeft\" is not a blendshape",
    );
    // Not glTF; truncated glb; no morph targets; a target without POSITION.
    let txt = env.path("x.gltf");
    std::fs::write(&txt, "hello").unwrap();
    fail(
        &[
            "character",
            "import",
            txt.to_str().unwrap(),
            "--landmarks",
            &good,
            "--out",
            out_s,
        ],
        "not glTF",
    );
    let glb = env.path("t.glb");
    write_glb(&mesh(false), &glb);
    let bytes = std::fs::read(&glb).unwrap();
    std::fs::write(&glb, &bytes[..bytes.len() / 2]).unwrap();
    fail(
        &[
            "character",
            "import",
            glb.to_str().unwrap(),
            "--landmarks",
            &good,
            "--out",
            out_s,
        ],
        "runs past the end",
    );
    let mut m = mesh(false);
    m.json["meshes"][0]["primitives"][0]["targets"] = json!([]);
    let none = env.path("none.gltf");
    write_gltf_base64(&m, &none);
    fail(
        &[
            "character",
            "import",
            none.to_str().unwrap(),
            "--landmarks",
            &good,
            "--out",
            out_s,
        ],
        "no mesh has morph targets",
    );
    let mut m = mesh(false);
    m.json["meshes"][0]["primitives"][0]["targets"][1] = json!({"NORMAL": 1});
    let nopos = env.path("nopos.gltf");
    write_gltf_base64(&m, &nopos);
    fail(
        &[
            "character",
            "import",
            nopos.to_str().unwrap(),
            "--landmarks",
            &good,
            "--out",
            out_s,
        ],
        "morph target 1 (mouthSmileLeft) has no POSITION",
    );
}

#[test]
fn validate_and_show_on_the_default_and_broken_files() {
    let env = Env::new();
    let s = env.json(&["character", "show"]);
    assert_eq!(s["name"], "facereel-default");
    assert_eq!(s["targets"], 66);
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("models/character-default.json"),
    )
    .unwrap();
    let mut c: Value = serde_json::from_str(&text).unwrap();
    c["blendshapes"][2]["deltas"].as_array_mut().unwrap().pop();
    let bad = env.path("bad.json");
    std::fs::write(&bad, serde_json::to_string(&c).unwrap()).unwrap();
    let o = env.run(&["character", "validate", bad.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("/blendshapes/2/deltas"),
        "{err}"
    );
    let o = env.run(&[
        "character",
        "validate",
        env.path("missing.json").to_str().unwrap(),
    ]);
    assert!(
        !o.status.success()
            && String::from_utf8_lossy(&o.stderr).contains("cannot read character file")
    );
}

/// Synthetic: the default character against the retargeting stage's own data
/// files, read through `retarget`'s loaders (the character crate reads the
/// same JSON itself, so this checks the two readings agree).
#[test]
fn the_default_character_names_arkit_in_order_and_keeps_the_reasonable_array() {
    let c = facereel::character::Character::default_character().unwrap();
    let arkit = facereel::retarget::BlendshapeSet::arkit52().unwrap();
    assert_eq!(
        &c.names()[..52],
        &arkit
            .blendshapes
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>()[..]
    );
    let ra = facereel::retarget::ReasonableArray::default_array().unwrap();
    for p in &ra.disallowed {
        assert!(c.disallowed.contains(p), "{p:?}");
    }
}

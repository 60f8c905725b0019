//! A character from a glTF 2.0 mesh with morph targets (`facereel character
//! import`), so users bring their own rig. Read by hand from the JSON and its
//! buffers: `.gltf` with base64 `data:` URIs or external `.bin` files, and
//! binary `.glb`. The neutral face is the primitive's POSITION at the 68
//! landmark vertices, each target's deltas its morph target's POSITION
//! displacement there (sparse accessors included). Coordinates are the
//! mesh's own (node transforms are not applied); glTF's axes (+y up, the
//! asset facing +z, +x to its left) are the character file's, and metres
//! become millimetres (`scale`, 1000 by default).

use anyhow::{anyhow, bail, Context, Result};
use serde_json::Value;
use std::path::Path;

use super::{Blendshape, Character, LANDMARKS, P3};

/// How `facereel character import` reads a glTF file.
pub struct ImportOptions {
    /// The character's name (default: the file's stem).
    pub name: Option<String>,
    /// Which mesh, by name or index (default: the first with morph targets).
    pub mesh: Option<String>,
    /// Exactly these targets, in this order (default: every morph target, in mesh order).
    pub blendshapes: Option<Vec<String>>,
    /// The character's Reasonable-Array (default: the pairs of
    /// `models/reasonable-array.json` whose two targets the character has).
    pub disallowed: Option<Vec<[String; 2]>>,
    /// Multiplies every coordinate (glTF metres to millimetres: 1000).
    pub scale: f32,
}

impl Default for ImportOptions {
    fn default() -> Self {
        ImportOptions {
            name: None,
            mesh: None,
            blendshapes: None,
            disallowed: None,
            scale: 1000.0,
        }
    }
}

/// The 68 landmark vertex indices: a JSON array, or an object with an `indices` array.
pub fn read_landmark_indices(path: &Path) -> Result<Vec<usize>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read landmark index file {}", path.display()))?;
    let v: Value = serde_json::from_str(&text)
        .map_err(|e| anyhow!("landmark index file {} is not JSON: {e}", path.display()))?;
    let arr = match &v {
        Value::Array(a) => a,
        Value::Object(o) => o.get("indices").and_then(Value::as_array).ok_or_else(|| {
            anyhow!(
                "landmark index file {}: expected an array of 68 vertex indices or {{\"indices\": [...]}}",
                path.display()
            )
        })?,
        _ => bail!(
            "landmark index file {}: expected an array of 68 vertex indices",
            path.display()
        ),
    };
    let mut out = Vec::with_capacity(arr.len());
    for (i, x) in arr.iter().enumerate() {
        let n = x.as_u64().ok_or_else(|| {
            anyhow!(
                "landmark index file {}: entry {i} is {x}, not a vertex index (a whole number >= 0)",
                path.display()
            )
        })?;
        out.push(n as usize);
    }
    if out.len() != LANDMARKS {
        bail!(
            "landmark index file {} lists {} vertices; it needs one per iBUG landmark ({LANDMARKS}), in iBUG order",
            path.display(),
            out.len()
        );
    }
    Ok(out)
}

struct Gltf {
    json: Value,
    buffers: Vec<Vec<u8>>,
}

const GLB_MAGIC: u32 = 0x4654_6c67; // "glTF"
const CHUNK_JSON: u32 = 0x4E4F_534A;
const CHUNK_BIN: u32 = 0x004E_4942;

fn u32_at(b: &[u8], at: usize) -> Result<u32> {
    let s = b
        .get(at..at + 4)
        .ok_or_else(|| anyhow!("the file ends inside its header (byte {at})"))?;
    Ok(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
}

fn read(path: &Path) -> Result<Gltf> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let (json_bytes, bin) = if bytes.len() >= 4 && u32_at(&bytes, 0)? == GLB_MAGIC {
        let version = u32_at(&bytes, 4)?;
        if version != 2 {
            bail!("a glb of version {version}; only glTF 2.0 is read");
        }
        let mut at = 12;
        let (mut json, mut bin) = (None, None);
        while at + 8 <= bytes.len() {
            let len = u32_at(&bytes, at)? as usize;
            let kind = u32_at(&bytes, at + 4)?;
            let data = bytes
                .get(at + 8..at + 8 + len)
                .ok_or_else(|| anyhow!("a glb chunk runs past the end of the file"))?;
            match kind {
                CHUNK_JSON if json.is_none() => json = Some(data.to_vec()),
                CHUNK_BIN if bin.is_none() => bin = Some(data.to_vec()),
                _ => {}
            }
            at += 8 + len;
        }
        (
            json.ok_or_else(|| anyhow!("the glb has no JSON chunk"))?,
            bin,
        )
    } else {
        (bytes, None)
    };
    let json: Value = serde_json::from_slice(&json_bytes)
        .map_err(|e| anyhow!("not glTF: its JSON does not parse ({e})"))?;
    let version = json["asset"]["version"].as_str().unwrap_or("");
    if !version.starts_with('2') {
        bail!("asset.version is {version:?}; only glTF 2.0 is read (export as glTF 2.0)");
    }
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut buffers = Vec::new();
    for (i, b) in json["buffers"].as_array().into_iter().flatten().enumerate() {
        let data = match b["uri"].as_str() {
            None if i == 0 => bin
                .clone()
                .ok_or_else(|| anyhow!("buffers[0] has no uri and there is no glb binary chunk"))?,
            None => bail!("buffers[{i}] has no uri"),
            Some(uri) if uri.starts_with("data:") => {
                let (head, payload) = uri
                    .split_once(',')
                    .ok_or_else(|| anyhow!("buffers[{i}]: a data URI without a comma"))?;
                if !head.ends_with(";base64") {
                    bail!("buffers[{i}]: only base64 data URIs are read");
                }
                base64(payload).with_context(|| format!("buffers[{i}]: bad base64"))?
            }
            Some(uri) => {
                let p = dir.join(uri);
                std::fs::read(&p).with_context(|| {
                    format!(
                        "buffers[{i}]: cannot read {} (keep the .bin beside the .gltf)",
                        p.display()
                    )
                })?
            }
        };
        let need = b["byteLength"].as_u64().unwrap_or(0) as usize;
        if data.len() < need {
            bail!(
                "buffers[{i}] holds {} bytes but declares {need}",
                data.len()
            );
        }
        buffers.push(data);
    }
    Ok(Gltf { json, buffers })
}

fn base64(s: &str) -> Result<Vec<u8>> {
    let mut out = Vec::with_capacity(s.len() * 3 / 4);
    let (mut acc, mut bits) = (0u32, 0u32);
    for c in s.bytes() {
        let v = match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' | b'-' => 62,
            b'/' | b'_' => 63,
            b'=' | b'\n' | b'\r' | b' ' => continue,
            _ => bail!("the character {:?} is not base64", c as char),
        };
        acc = (acc << 6) | v as u32;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
            acc &= (1 << bits) - 1;
        }
    }
    Ok(out)
}

impl Gltf {
    fn view(&self, index: usize) -> Result<(&[u8], usize)> {
        let v = &self.json["bufferViews"][index];
        if v.is_null() {
            bail!("bufferViews[{index}] does not exist");
        }
        let b = v["buffer"].as_u64().unwrap_or(u64::MAX) as usize;
        let buf = self.buffers.get(b).ok_or_else(|| {
            anyhow!("bufferViews[{index}] names buffer {b}, which does not exist")
        })?;
        let off = v["byteOffset"].as_u64().unwrap_or(0) as usize;
        let len = v["byteLength"].as_u64().unwrap_or(0) as usize;
        let data = buf
            .get(off..off + len)
            .ok_or_else(|| anyhow!("bufferViews[{index}] runs past the end of buffer {b}"))?;
        Ok((data, v["byteStride"].as_u64().unwrap_or(0) as usize))
    }

    /// A float VEC3 accessor (POSITION and its morph displacements), sparse or not.
    fn vec3(&self, index: usize) -> Result<Vec<P3>> {
        let a = &self.json["accessors"][index];
        if a.is_null() {
            bail!("accessors[{index}] does not exist");
        }
        if a["type"] != "VEC3" || a["componentType"] != 5126 {
            bail!(
                "accessors[{index}] is {} of component type {}; positions must be float VEC3",
                a["type"],
                a["componentType"]
            );
        }
        let count = a["count"].as_u64().unwrap_or(0) as usize;
        let mut out = vec![[0f32; 3]; count];
        if let Some(view) = a["bufferView"].as_u64() {
            let (data, stride) = self.view(view as usize)?;
            let stride = if stride == 0 { 12 } else { stride };
            let off = a["byteOffset"].as_u64().unwrap_or(0) as usize;
            for (i, p) in out.iter_mut().enumerate() {
                let at = off + i * stride;
                let s = data
                    .get(at..at + 12)
                    .ok_or_else(|| anyhow!("accessors[{index}] runs past its buffer view"))?;
                for (k, v) in p.iter_mut().enumerate() {
                    *v = f32::from_le_bytes([s[4 * k], s[4 * k + 1], s[4 * k + 2], s[4 * k + 3]]);
                }
            }
        }
        if let Some(sp) = a.get("sparse") {
            let n = sp["count"].as_u64().unwrap_or(0) as usize;
            let ix = &sp["indices"];
            let (idata, _) = self.view(ix["bufferView"].as_u64().unwrap_or(u64::MAX) as usize)?;
            let ioff = ix["byteOffset"].as_u64().unwrap_or(0) as usize;
            let size = match ix["componentType"].as_u64() {
                Some(5121) => 1,
                Some(5123) => 2,
                Some(5125) => 4,
                other => bail!("accessors[{index}].sparse.indices: component type {other:?}"),
            };
            let vs = &sp["values"];
            let (vdata, _) = self.view(vs["bufferView"].as_u64().unwrap_or(u64::MAX) as usize)?;
            let voff = vs["byteOffset"].as_u64().unwrap_or(0) as usize;
            for k in 0..n {
                let at = ioff + k * size;
                let b = idata.get(at..at + size).ok_or_else(|| {
                    anyhow!("accessors[{index}]: sparse indices run past their view")
                })?;
                let i = match size {
                    1 => b[0] as usize,
                    2 => u16::from_le_bytes([b[0], b[1]]) as usize,
                    _ => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize,
                };
                let at = voff + k * 12;
                let s = vdata.get(at..at + 12).ok_or_else(|| {
                    anyhow!("accessors[{index}]: sparse values run past their view")
                })?;
                let p = out.get_mut(i).ok_or_else(|| {
                    anyhow!("accessors[{index}]: sparse index {i} >= count {count}")
                })?;
                for (c, v) in p.iter_mut().enumerate() {
                    *v = f32::from_le_bytes([s[4 * c], s[4 * c + 1], s[4 * c + 2], s[4 * c + 3]]);
                }
            }
        }
        Ok(out)
    }
}

/// Build a character file from `path`'s mesh and the 68 landmark vertex indices.
pub fn import(path: &Path, landmarks: &[usize], opts: &ImportOptions) -> Result<Character> {
    if landmarks.len() != LANDMARKS {
        bail!(
            "{} landmark vertex indices; a character needs one per iBUG landmark ({LANDMARKS})",
            landmarks.len()
        );
    }
    if !(opts.scale.is_finite() && opts.scale > 0.0) {
        bail!("--scale must be a positive number, not {}", opts.scale);
    }
    let g = read(path).with_context(|| format!("glTF file {}", path.display()))?;
    let meshes = g.json["meshes"].as_array().cloned().unwrap_or_default();
    let has_targets = |m: &Value| {
        m["primitives"].as_array().is_some_and(|ps| {
            ps.iter()
                .any(|p| p["targets"].as_array().is_some_and(|t| !t.is_empty()))
        })
    };
    let mesh_label = |i: usize, m: &Value| match m["name"].as_str() {
        Some(n) => format!("mesh {i} ({n})"),
        None => format!("mesh {i}"),
    };
    let (mi, mesh) = match &opts.mesh {
        Some(sel) => meshes
            .iter()
            .enumerate()
            .find(|(i, m)| m["name"].as_str() == Some(sel.as_str()) || sel == &i.to_string())
            .ok_or_else(|| {
                let all: Vec<String> = meshes.iter().enumerate().map(|(i, m)| mesh_label(i, m)).collect();
                anyhow!("{}: no mesh {sel:?} (meshes: {})", path.display(), all.join(", "))
            })?,
        None => meshes.iter().enumerate().find(|(_, m)| has_targets(m)).ok_or_else(|| {
            anyhow!(
                "{}: no mesh has morph targets; export the rig's blendshapes (shape keys) as glTF morph targets",
                path.display()
            )
        })?,
    };
    let label = mesh_label(mi, mesh);
    let prim = mesh["primitives"]
        .as_array()
        .and_then(|ps| ps.iter().find(|p| p["targets"].is_array()))
        .ok_or_else(|| {
            anyhow!(
                "{}: {label} has no primitive with morph targets",
                path.display()
            )
        })?;
    let pos = prim["attributes"]["POSITION"]
        .as_u64()
        .ok_or_else(|| anyhow!("{}: {label} has no POSITION attribute", path.display()))?;
    let base = g
        .vec3(pos as usize)
        .with_context(|| format!("{label} POSITION"))?;
    for (k, &v) in landmarks.iter().enumerate() {
        if v >= base.len() {
            bail!(
                "landmark {k} is vertex {v}, but {label} has {} vertices (indices 0-{}); the indices are of its first primitive with morph targets",
                base.len(),
                base.len().saturating_sub(1)
            );
        }
    }
    let targets = prim["targets"].as_array().cloned().unwrap_or_default();
    let names: Vec<String> = mesh["extras"]["targetNames"]
        .as_array()
        .or_else(|| prim["extras"]["targetNames"].as_array())
        .map(|a| a.iter().map(|v| v.as_str().unwrap_or("").to_string()).collect())
        .ok_or_else(|| {
            anyhow!(
                "{}: {label}'s morph targets have no names (extras.targetNames); export with shape-key names",
                path.display()
            )
        })?;
    if names.len() != targets.len() {
        bail!(
            "{}: {label} names {} morph targets but has {}",
            path.display(),
            names.len(),
            targets.len()
        );
    }
    let wanted: Vec<String> = opts.blendshapes.clone().unwrap_or_else(|| names.clone());
    let scale = opts.scale;
    let mut blendshapes = Vec::new();
    for name in &wanted {
        let t = names.iter().position(|n| n == name).ok_or_else(|| {
            anyhow!(
                "{}: morph target {name:?} is missing from {label} (it has: {}); add it to the rig or leave it out of --blendshapes",
                path.display(),
                names.join(", ")
            )
        })?;
        let acc = targets[t]["POSITION"].as_u64().ok_or_else(|| {
            anyhow!(
                "{}: morph target {t} ({name}) has no POSITION displacement",
                path.display()
            )
        })?;
        let d = g
            .vec3(acc as usize)
            .with_context(|| format!("morph target {t} ({name})"))?;
        if d.len() != base.len() {
            bail!(
                "{}: morph target {t} ({name}) has {} vertices, POSITION has {}",
                path.display(),
                d.len(),
                base.len()
            );
        }
        blendshapes.push(Blendshape {
            name: name.clone(),
            description: String::new(),
            deltas: landmarks.iter().map(|&v| d[v].map(|x| x * scale)).collect(),
        });
    }
    let present = |n: &str| wanted.iter().any(|w| w == n);
    let disallowed = match &opts.disallowed {
        Some(p) => p.clone(),
        None => {
            let ra: Value =
                serde_json::from_str(include_str!("../../../models/reasonable-array.json"))?;
            ra["disallowed"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(|p| Some([p[0].as_str()?.to_string(), p[1].as_str()?.to_string()]))
                .filter(|[a, b]| present(a) && present(b))
                .collect()
        }
    };
    let name = opts.name.clone().unwrap_or_else(|| {
        path.file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "imported".into())
    });
    let c = Character {
        name,
        source: format!(
            "imported from {} ({label}, {} of its {} morph targets, landmark vertices given) by facereel character import",
            path.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default(),
            blendshapes.len(),
            targets.len()
        ),
        units: "mm".into(),
        neutral: landmarks.iter().map(|&v| base[v].map(|x| x * scale)).collect(),
        blendshapes,
        disallowed,
    };
    // Through the schema too, so an imported file is one `character validate` accepts.
    Character::from_json(
        &serde_json::to_string(&c)?,
        &format!("imported from {}", path.display()),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_decodes() {
        assert_eq!(base64("aGVsbG8=").unwrap(), b"hello");
        assert_eq!(base64("AAEC").unwrap(), vec![0, 1, 2]);
        assert!(base64("a*b").is_err());
    }
}

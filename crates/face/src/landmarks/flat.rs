//! A flat copy of a parsed shape predictor, kept in the models folder so that the next
//! process reads its 65 MB of leaves as one block instead of parsing dlib's variable-length
//! numbers again: on the 2-core development machine a fresh process loads the 68-point model
//! in about 125 ms from the `.dat` file, and in about 25 ms from its flat copy.
//!
//! The copy is derived data: it names the source file's size and modification time, and a
//! copy that names another, or is damaged (its CRC-32 does not match), or breaks any of the
//! rules the parser checks, is ignored and written again from the source.
//!
//! Layout, little endian: `MAGIC`, `VERSION` (u32), the source's size (u64), modification
//! time (i64 seconds, u32 nanoseconds), the body's length (u64) and CRC-32 (u32); then the
//! body: the mean shape (u64 count, f32s), the cascades (u64 count), each its anchors (u64
//! count, u32s), offsets (u64 count, two f32s each), splits (u64 count, u32 u32 f32 each) and
//! trees (u64 count, u32 u32 u32 each); then the leaves (u64 count, f32s).

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use std::time::UNIX_EPOCH;

use super::{leaf_buffer, Cascade, ShapePredictor, Split, Tree};

const MAGIC: &[u8; 8] = b"FRLMFLAT";
/// Raised whenever the layout or what the parser accepts changes.
const VERSION: u32 = 1;
pub(crate) const HEADER: usize = 8 + 4 + 8 + 8 + 4 + 8 + 4;

/// What a flat copy was made from: the source file's size and modification time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct SourceKey {
    pub(crate) len: u64,
    pub(crate) secs: i64,
    pub(crate) nanos: u32,
}

impl SourceKey {
    pub(crate) fn of(path: &Path) -> Result<SourceKey> {
        let m = std::fs::metadata(path).with_context(|| format!("reading {}", path.display()))?;
        let (secs, nanos) = match m.modified()?.duration_since(UNIX_EPOCH) {
            Ok(d) => (
                i64::try_from(d.as_secs()).unwrap_or(i64::MAX),
                d.subsec_nanos(),
            ),
            Err(before) => {
                let d = before.duration();
                (
                    -i64::try_from(d.as_secs()).unwrap_or(i64::MAX),
                    d.subsec_nanos(),
                )
            }
        };
        Ok(SourceKey {
            len: m.len(),
            secs,
            nanos,
        })
    }
}

/// Where the flat copy of the model file `source` lives in `dir`.
pub(crate) fn copy_path(dir: &Path, source: &Path) -> PathBuf {
    let name = source
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "landmarks".to_string());
    dir.join(format!("{name}.flat"))
}

/// The flat copy of `p`, made from a source with `key`.
pub(crate) fn to_bytes(p: &ShapePredictor, key: SourceKey) -> Vec<u8> {
    let mut body = Vec::with_capacity(p.leaves.len() * 4 + (1 << 20));
    floats(&mut body, &p.initial_shape);
    count(&mut body, p.cascades.len());
    for c in &p.cascades {
        count(&mut body, c.anchors.len());
        for a in &c.anchors {
            body.extend_from_slice(&a.to_le_bytes());
        }
        count(&mut body, c.deltas.len());
        for d in &c.deltas {
            body.extend_from_slice(&d[0].to_le_bytes());
            body.extend_from_slice(&d[1].to_le_bytes());
        }
        count(&mut body, c.splits.len());
        for s in &c.splits {
            body.extend_from_slice(&s.idx1.to_le_bytes());
            body.extend_from_slice(&s.idx2.to_le_bytes());
            body.extend_from_slice(&s.thresh.to_le_bytes());
        }
        count(&mut body, c.trees.len());
        for t in &c.trees {
            body.extend_from_slice(&t.first_split.to_le_bytes());
            body.extend_from_slice(&t.num_splits.to_le_bytes());
            body.extend_from_slice(&t.first_leaf.to_le_bytes());
        }
    }
    floats(&mut body, &p.leaves);
    let mut out = Vec::with_capacity(HEADER + body.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(&key.len.to_le_bytes());
    out.extend_from_slice(&key.secs.to_le_bytes());
    out.extend_from_slice(&key.nanos.to_le_bytes());
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(&body).to_le_bytes());
    out.extend_from_slice(&body);
    out
}

fn count(out: &mut Vec<u8>, n: usize) {
    out.extend_from_slice(&(n as u64).to_le_bytes());
}

fn floats(out: &mut Vec<u8>, v: &[f32]) {
    count(out, v.len());
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
}

/// The predictor in the flat copy `bytes`, if it was made from a source with `key`;
/// every rule the parser checks is checked again, so a damaged copy is an error and
/// never a fault in `predict`.
pub(crate) fn from_bytes(bytes: &[u8], key: SourceKey) -> Result<ShapePredictor> {
    let mut r = Cursor { bytes, pos: 0 };
    if r.take(8)? != MAGIC {
        bail!("not a flat landmark model");
    }
    let version = r.u32()?;
    if version != VERSION {
        bail!("flat landmark model version {version}, this build reads {VERSION}");
    }
    let made_from = SourceKey {
        len: r.u64()?,
        secs: r.u64()? as i64,
        nanos: r.u32()?,
    };
    if made_from != key {
        bail!("made from another version of the model file");
    }
    let body_len = r.u64()?;
    let crc = r.u32()?;
    let body = &bytes[r.pos..];
    if body.len() as u64 != body_len {
        bail!("{} body bytes, the header says {body_len}", body.len());
    }
    if crc32fast::hash(body) != crc {
        bail!("damaged (its checksum does not match)");
    }
    let mut r = Cursor {
        bytes: body,
        pos: 0,
    };
    let initial_shape = r.floats(None)?;
    // A cascade takes at least its four counts.
    let n = r.len(32)?;
    let mut cascades = Vec::with_capacity(n);
    for _ in 0..n {
        let anchors = r.list(4, Cursor::u32)?;
        let deltas = r.list(8, |r| Ok([r.f32()?, r.f32()?]))?;
        let splits = r.list(12, |r| {
            Ok(Split {
                idx1: r.u32()?,
                idx2: r.u32()?,
                thresh: r.f32()?,
            })
        })?;
        let trees = r.list(12, |r| {
            Ok(Tree {
                first_split: r.u32()?,
                num_splits: r.u32()?,
                first_leaf: r.u32()?,
            })
        })?;
        cascades.push(Cascade {
            anchors,
            deltas,
            splits,
            trees,
        });
    }
    let leaves = r.floats(Some(leaf_buffer))?;
    if r.pos != body.len() {
        bail!("{} bytes after the leaves", body.len() - r.pos);
    }
    ShapePredictor::assemble(initial_shape, cascades, leaves)
}

struct Cursor<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl Cursor<'_> {
    fn take(&mut self, n: usize) -> Result<&[u8]> {
        let Some(b) = self.bytes.get(self.pos..self.pos.saturating_add(n)) else {
            bail!("ends early (at byte {})", self.pos);
        };
        self.pos += n;
        Ok(b)
    }

    fn u32(&mut self) -> Result<u32> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn f32(&mut self) -> Result<f32> {
        Ok(f32::from_bits(self.u32()?))
    }

    fn u64(&mut self) -> Result<u64> {
        let b = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }

    /// A count of items of `size` bytes each, no more than what is left can hold.
    fn len(&mut self, size: usize) -> Result<usize> {
        let at = self.pos;
        let n = self.u64()?;
        match usize::try_from(n) {
            Ok(n) if n.saturating_mul(size) <= self.bytes.len() - self.pos => Ok(n),
            _ => bail!("a count of {n} at byte {at}, more than the rest holds"),
        }
    }

    /// A counted run of items of `size` bytes each, read by `item`.
    fn list<T>(
        &mut self,
        size: usize,
        mut item: impl FnMut(&mut Self) -> Result<T>,
    ) -> Result<Vec<T>> {
        let n = self.len(size)?;
        (0..n).map(|_| item(self)).collect()
    }

    /// A counted run of floats, into a buffer `alloc` makes for a byte length, if given.
    fn floats(&mut self, alloc: Option<fn(usize) -> Vec<f32>>) -> Result<Vec<f32>> {
        let n = self.len(4)?;
        let raw = self.take(n * 4)?;
        let mut v = match alloc {
            Some(make) => make(n * 4),
            None => Vec::with_capacity(n),
        };
        v.extend(
            raw.chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        );
        Ok(v)
    }
}

/// For tests: set the header's body length and checksum to those of the bytes after it,
/// so that damage past the checksum reaches the checks behind it.
#[cfg(test)]
pub(crate) fn reseal(bytes: &mut [u8]) {
    if bytes.len() < HEADER {
        return;
    }
    let body_len = (bytes.len() - HEADER) as u64;
    let crc = crc32fast::hash(&bytes[HEADER..]);
    bytes[HEADER - 12..HEADER - 4].copy_from_slice(&body_len.to_le_bytes());
    bytes[HEADER - 4..HEADER].copy_from_slice(&crc.to_le_bytes());
}

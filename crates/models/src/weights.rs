//! The stored weights of an ONNX model, read straight from its protobuf
//! bytes: each float tensor (graph initializers, `Constant` nodes, and those
//! of subgraphs) and where its values lie, so a model whose weights hold a
//! NaN or an infinity is refused before it computes anything.
//!
//! Wire format: `ModelProto.graph = 7`; `GraphProto.node = 1`,
//! `.initializer = 5`; `NodeProto.attribute = 5`; `AttributeProto.t = 5`,
//! `.g = 6`, `.tensors = 10`, `.graphs = 11`; `TensorProto.data_type = 2`,
//! `.float_data = 4`, `.name = 8`, `.raw_data = 9`, `.double_data = 10`.

use anyhow::{bail, Result};

/// ONNX `TensorProto.DataType` values this reader checks.
const FLOAT: u64 = 1;
const FLOAT16: u64 = 10;
const DOUBLE: u64 = 11;
const BFLOAT16: u64 = 16;

/// One stored float tensor: its name, element type and the byte range of its values.
#[derive(Clone, Debug, PartialEq)]
pub struct FloatTensor {
    /// The initializer's name.
    pub name: String,
    /// ONNX's element type code (1 float, 10 float16, 11 double, 16 bfloat16).
    pub data_type: u64,
    /// Where the values are in the file, and how they are laid out.
    pub values: std::ops::Range<usize>,
    /// Element width in bytes (2, 4 or 8).
    pub width: usize,
}

struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
    end: usize,
}

enum Field {
    Varint(u64),
    Bytes(std::ops::Range<usize>),
    Fixed,
}

impl<'a> Reader<'a> {
    fn varint(&mut self) -> Result<u64> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let Some(&b) = self.buf.get(self.pos).filter(|_| self.pos < self.end) else {
                bail!("truncated varint at byte {}", self.pos);
            };
            self.pos += 1;
            v |= u64::from(b & 0x7f) << shift;
            if b & 0x80 == 0 {
                return Ok(v);
            }
        }
        bail!("overlong varint at byte {}", self.pos)
    }

    fn next(&mut self) -> Result<Option<(u64, Field)>> {
        if self.pos >= self.end {
            return Ok(None);
        }
        let key = self.varint()?;
        let (num, wire) = (key >> 3, key & 7);
        let field = match wire {
            0 => Field::Varint(self.varint()?),
            1 | 5 => {
                let n = if wire == 1 { 8 } else { 4 };
                if self.pos + n > self.end {
                    bail!("truncated field at byte {}", self.pos);
                }
                self.pos += n;
                Field::Fixed
            }
            2 => {
                let len = self.varint()? as usize;
                let start = self.pos;
                let stop = start
                    .checked_add(len)
                    .filter(|&s| s <= self.end)
                    .ok_or_else(|| {
                        anyhow::anyhow!("field at byte {start} runs past its message")
                    })?;
                self.pos = stop;
                Field::Bytes(start..stop)
            }
            w => bail!("unknown wire type {w} at byte {}", self.pos),
        };
        Ok(Some((num, field)))
    }
}

fn reader(buf: &[u8], r: std::ops::Range<usize>) -> Reader<'_> {
    Reader {
        buf,
        pos: r.start,
        end: r.end,
    }
}

/// The float tensors stored in the ONNX model `bytes`.
pub fn float_tensors(bytes: &[u8]) -> Result<Vec<FloatTensor>> {
    let mut out = Vec::new();
    let mut r = reader(bytes, 0..bytes.len());
    while let Some((num, f)) = r.next()? {
        if let (7, Field::Bytes(g)) = (num, f) {
            graph(bytes, g, &mut out, 0)?;
        }
    }
    Ok(out)
}

fn graph(
    b: &[u8],
    range: std::ops::Range<usize>,
    out: &mut Vec<FloatTensor>,
    depth: u32,
) -> Result<()> {
    if depth > 32 {
        bail!("subgraphs nested deeper than 32");
    }
    let mut r = reader(b, range);
    while let Some((num, f)) = r.next()? {
        match (num, f) {
            (5, Field::Bytes(t)) => tensor(b, t, out)?,
            (1, Field::Bytes(n)) => node(b, n, out, depth)?,
            _ => {}
        }
    }
    Ok(())
}

fn node(
    b: &[u8],
    range: std::ops::Range<usize>,
    out: &mut Vec<FloatTensor>,
    depth: u32,
) -> Result<()> {
    let mut r = reader(b, range);
    while let Some((num, f)) = r.next()? {
        if let (5, Field::Bytes(attr)) = (num, f) {
            let mut a = reader(b, attr);
            while let Some((num, f)) = a.next()? {
                match (num, f) {
                    (5 | 10, Field::Bytes(t)) => tensor(b, t, out)?,
                    (6 | 11, Field::Bytes(g)) => graph(b, g, out, depth + 1)?,
                    _ => {}
                }
            }
        }
    }
    Ok(())
}

fn tensor(b: &[u8], range: std::ops::Range<usize>, out: &mut Vec<FloatTensor>) -> Result<()> {
    let mut r = reader(b, range);
    let mut data_type = 0;
    let mut name = String::new();
    let mut raw = None;
    let mut packed_f32 = None;
    let mut packed_f64 = None;
    while let Some((num, f)) = r.next()? {
        match (num, f) {
            (2, Field::Varint(v)) => data_type = v,
            (8, Field::Bytes(n)) => name = String::from_utf8_lossy(&b[n]).into_owned(),
            (9, Field::Bytes(d)) => raw = Some(d),
            (4, Field::Bytes(d)) => packed_f32 = Some(d),
            (10, Field::Bytes(d)) => packed_f64 = Some(d),
            _ => {}
        }
    }
    let width = match data_type {
        FLOAT => 4,
        DOUBLE => 8,
        FLOAT16 | BFLOAT16 => 2,
        _ => return Ok(()),
    };
    let (values, width) = match (raw, packed_f32, packed_f64) {
        (Some(d), _, _) => (d, width),
        (None, Some(d), _) => (d, 4),
        (None, None, Some(d)) => (d, 8),
        _ => return Ok(()),
    };
    out.push(FloatTensor {
        name,
        data_type,
        values,
        width,
    });
    Ok(())
}

/// Whether the value of `width` bytes (little-endian) of type `data_type` is finite.
fn finite(v: &[u8], data_type: u64) -> bool {
    match v.len() {
        4 => f32::from_le_bytes([v[0], v[1], v[2], v[3]]).is_finite(),
        8 => f64::from_le_bytes(v.try_into().unwrap_or([0; 8])).is_finite(),
        // Half floats: all exponent bits set is an infinity or a NaN.
        2 if data_type == BFLOAT16 => (u16::from_le_bytes([v[0], v[1]]) >> 7) & 0xff != 0xff,
        2 => (u16::from_le_bytes([v[0], v[1]]) >> 10) & 0x1f != 0x1f,
        _ => true,
    }
}

/// Refuse a model whose stored weights hold a NaN or an infinity, naming
/// the tensor, how many values and the first index.
pub fn check_finite(bytes: &[u8]) -> Result<()> {
    // Bytes that do not parse as protobuf are left to ONNX Runtime, which
    // says the file is not a loadable model.
    let Ok(tensors) = float_tensors(bytes) else {
        return Ok(());
    };
    for t in tensors {
        let data = &bytes[t.values.clone()];
        let mut bad = 0usize;
        let mut first = None;
        for (i, v) in data.chunks_exact(t.width).enumerate() {
            if !finite(v, t.data_type) {
                bad += 1;
                first.get_or_insert(i);
            }
        }
        if let Some(first) = first {
            bail!(
                "its weights are damaged: tensor {:?} holds {bad} NaN or infinite value(s) \
                 (the first at index {first}); train or copy the model again",
                facereel_core::text::terminal_safe(&t.name)
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn iris() -> Option<Vec<u8>> {
        let p = facereel_core::checkout_dir().join(".cache/models/iris_landmark.onnx");
        std::fs::read(p).ok()
    }

    /// Real model (MediaPipe's iris landmark network, fetched by setup): its
    /// weights pass; one NaN, or one infinity, written into any tensor fails.
    #[test]
    fn real_model_weights_pass_and_one_non_finite_value_fails() {
        let bytes = iris().expect(".cache/models/iris_landmark.onnx: run scripts/setup.sh");
        check_finite(&bytes).unwrap();
        let tensors = float_tensors(&bytes).unwrap();
        assert!(tensors.len() > 20, "{} tensors", tensors.len());
        let total: usize = tensors.iter().map(|t| t.values.len() / t.width).sum();
        assert!(total > 100_000, "{total} values");
        for (k, t) in tensors.iter().enumerate().step_by(7) {
            let mut b = bytes.clone();
            let at = t.values.start + (t.values.len() / t.width / 2) * t.width;
            let bad: &[u8] = if k % 2 == 0 {
                &f32::NAN.to_le_bytes()
            } else {
                &f32::INFINITY.to_le_bytes()
            };
            b[at..at + 4].copy_from_slice(bad);
            let e = check_finite(&b).unwrap_err().to_string();
            assert!(e.contains(&t.name) && e.contains("1 NaN"), "{e}");
        }
    }

    /// Random damage (flipped bytes anywhere) never panics the reader: it
    /// either reads the tensors or says the file cannot be read.
    #[test]
    fn random_byte_flips_never_panic() {
        let bytes = iris().expect(".cache/models/iris_landmark.onnx: run scripts/setup.sh");
        let mut st = 0x1234_5678_9abc_def0u64;
        for _ in 0..200 {
            let mut b = bytes.clone();
            for _ in 0..200 {
                st ^= st << 13;
                st ^= st >> 7;
                st ^= st << 17;
                let at = (st % b.len() as u64) as usize;
                b[at] ^= (st >> 32) as u8 | 1;
            }
            let _ = check_finite(&b);
        }
        // Truncations too.
        for cut in [1, 2, 17, 1000, bytes.len() / 2] {
            let _ = check_finite(&bytes[..cut]);
        }
    }
}

//! A reader for dlib's binary serialization format (dlib/serialize.h), the parts a
//! `shape_predictor` file uses: integers, floats, column matrices, `dlib::vector<float,2>`
//! and `std::vector` lengths.
//!
//! The format, as dlib writes it:
//! - an integer is one control byte then its magnitude, little endian, in as many bytes as
//!   the low 4 bits of the control byte say; bit 7 is the sign (signed types only);
//! - a float is two integers, an `int64` mantissa then an `int16` exponent, the value being
//!   `mantissa * 2^exponent`; the exponents 32000, 32001 and 32002 (and above) stand for
//!   +inf, -inf and NaN. (dlib's comment says exponent first; its code writes the mantissa
//!   first, and the code is what the files hold.) A first byte with any of the bits 0x70
//!   set marks dlib's older text encoding of floats, which the predictor files do not use;
//! - a matrix is its row and column counts, both negated, then its elements row by row;
//! - a `std::vector` is its length (an `unsigned long`) then its elements.
//!
//! Every read is checked: running out of bytes, an over-long integer or a length that
//! cannot fit in what is left is an error, never a panic or a huge allocation.

use anyhow::{bail, Result};

/// Exponent values dlib reserves for the special floats (float_details.h).
const EXP_INF: i64 = 32000;
const EXP_NINF: i64 = 32001;

/// A cursor over the bytes of a serialized object.
pub(crate) struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    pub(crate) fn new(bytes: &'a [u8]) -> Self {
        Reader { bytes, pos: 0 }
    }

    /// Byte offset of the next read, for error messages.
    pub(crate) fn pos(&self) -> usize {
        self.pos
    }

    pub(crate) fn remaining(&self) -> usize {
        self.bytes.len() - self.pos
    }

    fn byte(&mut self) -> Result<u8> {
        match self.bytes.get(self.pos) {
            Some(&b) => {
                self.pos += 1;
                Ok(b)
            }
            None => bail!("the file ends early (at byte {})", self.pos),
        }
    }

    /// `size` little-endian bytes as an unsigned magnitude.
    fn magnitude(&mut self, size: usize) -> Result<u64> {
        let start = self.pos;
        let Some(raw) = self.bytes.get(start..start + size) else {
            bail!("the file ends early (an integer at byte {start} needs {size} bytes)");
        };
        self.pos += size;
        Ok(raw
            .iter()
            .rev()
            .fold(0u64, |acc, &b| (acc << 8) | u64::from(b)))
    }

    /// An unsigned integer of at most `width` bytes (8 for `unsigned long` on 64-bit Linux,
    /// which is what dlib's predictor files were written with).
    pub(crate) fn unsigned(&mut self, width: usize) -> Result<u64> {
        let at = self.pos;
        // dlib masks out the three reserved bits but keeps the sign bit, so a "negative"
        // unsigned reads as too long and is refused, as dlib refuses it.
        let size = usize::from(self.byte()? & 0x8F);
        if size == 0 || size > width {
            bail!("bad unsigned integer at byte {at} (control byte says {size} bytes)");
        }
        self.magnitude(size)
    }

    /// A signed integer of at most `width` bytes (8: `long`, `int64`; 4: `int`; 2: `int16`).
    pub(crate) fn signed(&mut self, width: usize) -> Result<i64> {
        let at = self.pos;
        let control = self.byte()?;
        let negative = control & 0x80 != 0;
        let size = usize::from(control & 0x0F);
        if size == 0 || size > width {
            bail!("bad integer at byte {at} (control byte says {size} bytes)");
        }
        let mag = self.magnitude(size)?;
        // The largest magnitude the target type holds (one more on the negative side).
        let max = (1u64 << (8 * width - 1)) - 1 + u64::from(negative);
        if mag > max {
            bail!("integer at byte {at} does not fit in {width} bytes");
        }
        Ok(if negative {
            0i64.wrapping_sub_unsigned(mag)
        } else {
            mag as i64
        })
    }

    /// A `float` as dlib serializes it: `int64` mantissa, `int16` exponent.
    pub(crate) fn float(&mut self) -> Result<f32> {
        let at = self.pos;
        match self.bytes.get(at) {
            Some(b) if b & 0x70 != 0 => {
                bail!("float at byte {at} uses dlib's old text encoding, which is not supported")
            }
            _ => {}
        }
        let mantissa = self.signed(8)?;
        let exponent = self.signed(2)?;
        Ok(decode_float(mantissa, exponent))
    }

    /// The same float when its bytes are all there and well formed (a predictor file's
    /// leaves are millions of them); `None` sends the caller to [`Reader::float`], which
    /// reads it again with its checks and says what is wrong. The two agree on every
    /// input they both accept.
    #[inline(always)]
    fn float_fast(&mut self) -> Option<f32> {
        // A mantissa takes at most 9 bytes and an exponent 3: 12 bytes cover both, and
        // let the mantissa be read as one 8-byte word.
        let b = self.bytes.get(self.pos..self.pos + 12)?;
        let c = b[0];
        let size = usize::from(c & 0x0F);
        if c & 0x70 != 0 || size == 0 || size > 8 {
            return None;
        }
        let word = u64::from_le_bytes([b[1], b[2], b[3], b[4], b[5], b[6], b[7], b[8]]);
        let mag = word & (u64::MAX >> (64 - 8 * size));
        let negative = c & 0x80 != 0;
        if mag > (i64::MAX as u64) + u64::from(negative) {
            return None;
        }
        let mantissa = if negative {
            0i64.wrapping_sub_unsigned(mag)
        } else {
            mag as i64
        };
        let e = 1 + size;
        let c = b[e];
        let esize = usize::from(c & 0x0F);
        if esize == 0 || esize > 2 {
            return None;
        }
        let word = u64::from(u16::from_le_bytes([b[e + 1], b[e + 2]]));
        let mag = if esize == 1 { word & 0xFF } else { word };
        let negative = c & 0x80 != 0;
        if mag > 0x7FFF + u64::from(negative) {
            return None;
        }
        let exponent = if negative { -(mag as i64) } else { mag as i64 };
        self.pos += e + 1 + esize;
        Some(decode_float(mantissa, exponent))
    }

    /// A `std::vector` length, refused when `len * min_elem_bytes` cannot fit in the bytes
    /// left, so a corrupt length never turns into a huge allocation.
    pub(crate) fn len(&mut self, min_elem_bytes: usize) -> Result<usize> {
        let at = self.pos;
        let len = self.unsigned(8)?;
        let fits = usize::try_from(len)
            .ok()
            .filter(|&n| n.saturating_mul(min_elem_bytes) <= self.remaining());
        match fits {
            Some(n) => Ok(n),
            None => bail!("length {len} at byte {at} is longer than the rest of the file"),
        }
    }

    /// A `matrix<float,0,1>`: a column of floats.
    pub(crate) fn column(&mut self) -> Result<Vec<f32>> {
        let mut out = Vec::new();
        self.column_into(&mut out)?;
        Ok(out)
    }

    /// A `matrix<float,0,1>` appended to `out` (so many small columns can share one flat
    /// buffer); returns its length.
    pub(crate) fn column_into(&mut self, out: &mut Vec<f32>) -> Result<usize> {
        let at = self.pos;
        let mut nr = self.signed(8)?;
        let mut nc = self.signed(8)?;
        // Newer files negate both counts; dlib flips both back when either is negative.
        if nr < 0 || nc < 0 {
            nr = -nr;
            nc = -nc;
        }
        if nc != 1 || nr < 0 {
            bail!("matrix at byte {at} is {nr}x{nc}, expected a column");
        }
        // Each float takes at least 4 bytes (two integers of at least 2 bytes each).
        let n = usize::try_from(nr)
            .ok()
            .filter(|&n| n.saturating_mul(4) <= self.remaining());
        let Some(n) = n else {
            bail!("matrix at byte {at} claims {nr} rows, more than the rest of the file holds");
        };
        out.reserve(n);
        for _ in 0..n {
            let v = match self.float_fast() {
                Some(v) => v,
                None => self.float()?,
            };
            out.push(v);
        }
        Ok(n)
    }
}

/// `mantissa * 2^exponent` as float_details::convert_to_T<float> computes it: the mantissa
/// is rounded to float first, then scaled (ldexpf), with dlib's special exponents.
pub(crate) fn decode_float(mantissa: i64, exponent: i64) -> f32 {
    if exponent < EXP_INF {
        ldexp_f32(mantissa as f32, exponent)
    } else if exponent == EXP_INF {
        f32::INFINITY
    } else if exponent == EXP_NINF {
        f32::NEG_INFINITY
    } else {
        f32::NAN
    }
}

/// `x * 2^e` rounded once to float, as ldexpf does. The product is exact in f64 for every
/// finite float and |e| <= 400, and beyond that the float result is 0 or infinite anyway.
fn ldexp_f32(x: f32, e: i64) -> f32 {
    // 2^e built from its bits (a normal f64 for any e in the clamped range).
    let scale = f64::from_bits(((e.clamp(-400, 400) + 1023) as u64) << 52);
    (f64::from(x) * scale) as f32
}

#[cfg(test)]
pub(crate) mod writer {
    //! The other direction, for tests: builds files in dlib's format.

    pub(crate) fn unsigned(out: &mut Vec<u8>, v: u64) {
        let bytes = v.to_le_bytes();
        let size = (8 - v.leading_zeros() as usize / 8).max(1);
        out.push(size as u8);
        out.extend_from_slice(&bytes[..size]);
    }

    pub(crate) fn signed(out: &mut Vec<u8>, v: i64) {
        let mag = v.unsigned_abs();
        let size = (8 - mag.leading_zeros() as usize / 8).max(1);
        out.push(size as u8 | if v < 0 { 0x80 } else { 0 });
        out.extend_from_slice(&mag.to_le_bytes()[..size]);
    }

    /// dlib's float encoding (float_details with 24 mantissa digits, low zero bytes
    /// shifted off).
    pub(crate) fn float(out: &mut Vec<u8>, v: f32) {
        let (mut m, mut e): (i64, i64) = if v.is_nan() {
            (0, 32002)
        } else if v == f32::INFINITY {
            (0, 32000)
        } else if v == f32::NEG_INFINITY {
            (0, 32001)
        } else if v == 0.0 {
            (0, 0)
        } else {
            let bits = v.to_bits();
            let biased = i64::from((bits >> 23) & 0xFF);
            let frac = i64::from(bits & 0x7F_FFFF);
            let (mant, exp) = if biased == 0 {
                (frac, -149)
            } else {
                (frac | 0x80_0000, biased - 150)
            };
            (if v < 0.0 { -mant } else { mant }, exp)
        };
        let mut i = 0;
        while i < 8 && m != 0 && m & 0xFF == 0 {
            m >>= 8;
            e += 8;
            i += 1;
        }
        signed(out, m);
        signed(out, e);
    }

    pub(crate) fn column(out: &mut Vec<u8>, v: &[f32]) {
        signed(out, -(v.len() as i64));
        signed(out, -1);
        for &x in v {
            float(out, x);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integers_read_as_dlib_writes_them() {
        // 0x01 0x01: one byte, value 1 (the predictor's version).
        assert_eq!(Reader::new(&[0x01, 0x01]).signed(4).unwrap(), 1);
        // 0x81 0x88: negative, one byte: -136 (a negated row count).
        assert_eq!(Reader::new(&[0x81, 0x88]).signed(8).unwrap(), -136);
        // two bytes little endian
        assert_eq!(
            Reader::new(&[0x02, 0x34, 0x12]).unsigned(8).unwrap(),
            0x1234
        );
        // the reserved bits are ignored
        assert_eq!(Reader::new(&[0x71, 0x05]).unsigned(8).unwrap(), 5);
        // a signed control byte on an unsigned field, too many bytes, or none: refused
        assert!(Reader::new(&[0x81, 0x05]).unsigned(8).is_err());
        assert!(Reader::new(&[0x03, 1, 2, 3]).signed(2).is_err());
        assert!(Reader::new(&[0x00]).unsigned(8).is_err());
        assert!(Reader::new(&[0x02, 0x01]).unsigned(8).is_err());
        assert!(Reader::new(&[]).unsigned(8).is_err());
        // magnitudes that overflow the type
        assert!(Reader::new(&[0x02, 0x00, 0x80]).signed(2).is_err());
        assert_eq!(Reader::new(&[0x82, 0x00, 0x80]).signed(2).unwrap(), -32768);
    }

    #[test]
    fn integers_round_trip() {
        let values = [
            0i64,
            1,
            -1,
            127,
            128,
            -255,
            65535,
            -65536,
            i64::MAX,
            i64::MIN + 1,
        ];
        let mut buf = Vec::new();
        for &v in &values {
            writer::signed(&mut buf, v);
        }
        let mut r = Reader::new(&buf);
        for &v in &values {
            assert_eq!(r.signed(8).unwrap(), v);
        }
        assert_eq!(r.remaining(), 0);
    }

    #[test]
    fn floats_decode_like_float_details() {
        // The first value of dlib's 68-point model: mantissa 0xf1384d, exponent -29.
        let bytes = [0x03, 0x4d, 0x38, 0xf1, 0x81, 0x1d];
        let v = Reader::new(&bytes).float().unwrap();
        assert_eq!(v, 0xf1384d as f32 / (1u64 << 29) as f32);
        assert_eq!(decode_float(3, -1), 1.5);
        assert_eq!(decode_float(-5, 2), -20.0);
        assert_eq!(decode_float(0, 12345), 0.0);
        assert_eq!(decode_float(1, 32000), f32::INFINITY);
        assert_eq!(decode_float(0, 32001), f32::NEG_INFINITY);
        assert!(decode_float(0, 32002).is_nan());
        assert!(decode_float(0, 32767).is_nan());
        // out of float range: infinity, or zero; subnormals are kept
        assert_eq!(decode_float(1, 200), f32::INFINITY);
        assert_eq!(decode_float(1, -200), 0.0);
        assert_eq!(decode_float(1, -149), f32::from_bits(1));
        // a mantissa wider than 24 bits is rounded to float before scaling
        assert_eq!(decode_float((1 << 40) + 1, -40), 1.0);
        // the old text encoding is refused, not misread
        assert!(Reader::new(b"1.5 ").float().is_err());
    }

    #[test]
    fn floats_round_trip_bit_for_bit() {
        let mut values = vec![0.0f32, 1.0, -1.0, 0.5, 1e-30, -3.4e38, f32::MIN_POSITIVE];
        values.push(f32::from_bits(7)); // a subnormal
        let mut state = 0x1234_5678_u32;
        for _ in 0..2000 {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            let v = f32::from_bits(state);
            if v.is_finite() {
                values.push(v);
            }
        }
        let mut buf = Vec::new();
        for &v in &values {
            writer::float(&mut buf, v);
        }
        let mut r = Reader::new(&buf);
        for &v in &values {
            assert_eq!(r.float().unwrap().to_bits(), v.to_bits(), "{v:e}");
        }
    }

    #[test]
    fn the_fast_float_reads_what_the_checked_one_reads() {
        // Every well-formed float takes the fast path and reads the same bits and bytes.
        let mut state = 0x9e37_79b9_u32;
        let mut step = || {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            state
        };
        let mut buf = Vec::new();
        let mut values = Vec::new();
        for _ in 0..3000 {
            let v = f32::from_bits(step());
            writer::float(&mut buf, v);
            values.push(v);
        }
        buf.extend_from_slice(&[0; 12]);
        let mut r = Reader::new(&buf);
        for v in values {
            let at = r.pos();
            let got = r.float_fast().expect("a well-formed float");
            let mut checked = Reader::new(&buf[at..]);
            let want = checked.float().unwrap();
            assert_eq!(got.to_bits(), want.to_bits(), "{v:e}");
            assert_eq!(r.pos() - at, checked.pos());
        }
        // Random and hostile bytes: whatever the fast path accepts, the checked path
        // accepts with the same value and length; whatever it refuses is left where it was.
        for _ in 0..20_000 {
            let bytes: Vec<u8> = (0..12 + step() % 4).map(|_| step() as u8).collect();
            let mut fast = Reader::new(&bytes);
            let mut checked = Reader::new(&bytes);
            match fast.float_fast() {
                Some(v) => {
                    let want = checked.float().unwrap();
                    assert!(v.to_bits() == want.to_bits() || (v.is_nan() && want.is_nan()));
                    assert_eq!(fast.pos(), checked.pos());
                }
                None => assert_eq!(fast.pos(), 0),
            }
        }
    }

    #[test]
    fn lengths_longer_than_the_data_are_refused() {
        let mut buf = Vec::new();
        writer::unsigned(&mut buf, 1 << 40);
        assert!(Reader::new(&buf).len(1).is_err());
        let mut buf = Vec::new();
        writer::unsigned(&mut buf, 3);
        buf.extend_from_slice(&[0; 3]);
        assert_eq!(Reader::new(&buf).len(1).unwrap(), 3);
        assert!(Reader::new(&buf).len(2).is_err());
        // a matrix that is not a column
        let mut buf = Vec::new();
        writer::signed(&mut buf, -2);
        writer::signed(&mut buf, -2);
        assert!(Reader::new(&buf).column().is_err());
    }
}

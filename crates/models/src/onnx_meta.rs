//! `metadata_props` of an ONNX model, written by appending to its bytes.
//!
//! ONNX's `ModelProto` field 14 is `repeated StringStringEntryProto
//! metadata_props`, with `key = 1` and `value = 2` (both strings). Protobuf
//! parsers merge fields in any order and append repeated ones, so entries
//! encoded and appended after a serialized `ModelProto` are read as part of
//! it: no ONNX library is needed to label a model.

/// Field 14, wire type 2 (length-delimited).
const METADATA_PROPS_TAG: u8 = (14 << 3) | 2;
/// Fields 1 and 2 of `StringStringEntryProto`, wire type 2.
const KEY_TAG: u8 = (1 << 3) | 2;
const VALUE_TAG: u8 = (2 << 3) | 2;

fn varint(mut v: u64, out: &mut Vec<u8>) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn string_field(tag: u8, s: &str, out: &mut Vec<u8>) {
    out.push(tag);
    varint(s.len() as u64, out);
    out.extend_from_slice(s.as_bytes());
}

/// The bytes of `metadata_props` entries for `props`, to append to a
/// serialized `ModelProto`.
pub(crate) fn encode_props(props: &[(String, String)]) -> Vec<u8> {
    let mut out = Vec::new();
    for (k, v) in props {
        let mut entry = Vec::new();
        string_field(KEY_TAG, k, &mut entry);
        string_field(VALUE_TAG, v, &mut entry);
        out.push(METADATA_PROPS_TAG);
        varint(entry.len() as u64, &mut out);
        out.extend_from_slice(&entry);
    }
    out
}

/// `model` with `props` added to its `metadata_props`.
pub fn with_props(mut model: Vec<u8>, props: &[(String, String)]) -> Vec<u8> {
    model.extend_from_slice(&encode_props(props));
    model
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn entries_are_length_delimited_field_14() {
        let b = encode_props(&[("k".into(), "vv".into())]);
        // tag 0x72, entry length 7: 0x0a 1 'k' 0x12 2 'v' 'v'
        assert_eq!(b, [0x72, 7, 0x0a, 1, b'k', 0x12, 2, b'v', b'v']);
        let long = "x".repeat(300);
        let b = encode_props(&[("a".into(), long)]);
        // 300 = 0xac 0x02 as a varint; the entry is 3 + 3 + 300 = 306 = 0xb2 0x02.
        assert_eq!(&b[..3], &[0x72, 0xb2, 0x02]);
        assert_eq!(&b[6..9], &[0x12, 0xac, 0x02]);
    }
}

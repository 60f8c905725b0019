//! Queries the data-set export needs: a fingerprint of everything in the
//! catalog that decides what an export contains, so a manifest says which
//! catalog state it was made from.

use anyhow::Result;
use sha2::{Digest, Sha256};

use super::Catalog;

impl Catalog {
    /// SHA-256 over the label set, the clip rows, every frame's label and
    /// flags and every face row, in a fixed order. Two catalogs with the same
    /// hash give the same export; an edit (label, trim, exclusion, face
    /// re-run) changes it. Audit rows and timestamps are left out on purpose:
    /// they do not change what is exported.
    pub fn state_hash(&self) -> Result<String> {
        let mut h = Sha256::new();
        // Fields are separated by unit separators and rows by newlines so that
        // no two different row sequences give the same byte stream.
        let mut put = |fields: &[String]| {
            h.update(fields.join("\u{1f}").as_bytes());
            h.update(b"\n");
        };
        put(&["labels".into(), self.labels.hash()]);
        let mut st = self.conn.prepare(
            "SELECT c.id, f.sha256, a.name, s.name, c.label, coalesce(c.side, ''), c.take,
                    c.seg_from, coalesce(c.seg_to, -1), coalesce(c.trim_in, -1),
                    coalesce(c.trim_out, -1), c.status, c.frame_count
             FROM clips c JOIN media_files f ON f.id = c.file_id
             JOIN actors a ON a.id = c.actor_id JOIN sessions s ON s.id = c.session_id
             ORDER BY c.id",
        )?;
        let mut rows = st.query([])?;
        while let Some(r) = rows.next()? {
            put(&[
                "clip".into(),
                r.get::<_, i64>(0)?.to_string(),
                r.get(1)?,
                r.get(2)?,
                r.get(3)?,
                r.get(4)?,
                r.get(5)?,
                r.get(6)?,
                r.get::<_, f64>(7)?.to_string(),
                r.get::<_, f64>(8)?.to_string(),
                r.get::<_, i64>(9)?.to_string(),
                r.get::<_, i64>(10)?.to_string(),
                r.get(11)?,
                r.get::<_, i64>(12)?.to_string(),
            ]);
        }
        let mut st = self.conn.prepare(
            "SELECT clip_id, idx, src_pts, label, coalesce(side, ''), in_trim, excluded
             FROM frames ORDER BY clip_id, idx",
        )?;
        let mut rows = st.query([])?;
        while let Some(r) = rows.next()? {
            put(&[
                "frame".into(),
                r.get::<_, i64>(0)?.to_string(),
                r.get::<_, i64>(1)?.to_string(),
                r.get::<_, i64>(2)?.to_string(),
                r.get(3)?,
                r.get(4)?,
                r.get::<_, i64>(5)?.to_string(),
                r.get::<_, i64>(6)?.to_string(),
            ]);
        }
        let mut st = self.conn.prepare(
            "SELECT clip_id, idx, found, coalesce(record, '') FROM faces ORDER BY clip_id, idx",
        )?;
        let mut rows = st.query([])?;
        while let Some(r) = rows.next()? {
            put(&[
                "face".into(),
                r.get::<_, i64>(0)?.to_string(),
                r.get::<_, i64>(1)?.to_string(),
                r.get::<_, i64>(2)?.to_string(),
                r.get(3)?,
            ]);
        }
        Ok(facereel_core::hash::hex(&h.finalize()))
    }
}

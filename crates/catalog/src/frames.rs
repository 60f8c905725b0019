//! Frame rows. A decode stages its rows in a connection-private TEMP table,
//! in batched transactions (bounded memory, and no lock held on the catalog
//! while it decodes), then replaces the clip's frames and faces with them and
//! marks the clip decoded in one short transaction. A decode killed at any
//! point therefore leaves its clip as it was (pending with no frame rows, or
//! decoded with its earlier rows): the staging table dies with the connection.

use anyhow::{bail, Result};
use rusqlite::{params, OptionalExtension};
use serde::Serialize;

use super::{audit, clips, Catalog};
use facereel_face::record::FaceRecord;

/// One 30 fps frame as the decoder found it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameRow {
    /// Index in the clip's 30 fps sequence.
    pub idx: u32,
    /// The source picture's pts, in the stream's time base.
    pub src_pts: i64,
    /// The same in seconds.
    pub src_time: f64,
}

/// A frame as stored, with the label it inherited from its clip.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct StoredFrame {
    /// The clip.
    pub clip_id: i64,
    /// Index in the clip's 30 fps sequence.
    pub idx: u32,
    /// The source picture's pts.
    pub src_pts: i64,
    /// The same in seconds.
    pub src_time: f64,
    /// The clip's label.
    pub label: String,
    /// The side of a sided label.
    pub side: Option<String>,
    /// Inside the clip's trim.
    pub in_trim: bool,
    /// Inside an exclusion.
    pub excluded: bool,
    /// The face stage's summary, when it ran on this frame.
    pub face: Option<FaceSummary>,
}

/// The scalar part of a face row (the full record: [`StoredFace`]).
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct FaceSummary {
    /// Whether a face was found.
    pub found: bool,
    /// The detector's score.
    pub score: Option<f64>,
    /// Openness of the subject's right eye.
    pub open_right: Option<f64>,
    /// Openness of the left eye.
    pub open_left: Option<f64>,
    /// Head yaw, degrees.
    pub yaw: Option<f64>,
    /// Head pitch, degrees.
    pub pitch: Option<f64>,
    /// Head roll, degrees.
    pub roll: Option<f64>,
    /// The record's quality flags.
    pub flags: u32,
}

/// The face stage's result for a stored frame.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct StoredFace {
    /// The clip.
    pub clip_id: i64,
    /// The frame's index.
    pub idx: u32,
    /// Whether a face was found.
    pub found: bool,
    /// The record, when found.
    pub record: Option<FaceRecord>,
}

/// Rows per staging transaction.
const BATCH: usize = 4096;

/// Frame and face rows of one clip, staged in batches and made visible
/// all at once by `commit`: a decode that stops half-way leaves the
/// clip's earlier rows as they were.
pub struct FrameWriter<'c> {
    cat: &'c Catalog,
    clip: i64,
    buf: Vec<FrameRow>,
    faces: Vec<(u32, Option<FaceRecord>)>,
    staged: u64,
    faces_staged: u64,
    /// Replace only the clip's face rows (its frames stay as they are).
    faces_only: bool,
    face_models: Option<String>,
}

impl Catalog {
    /// Start writing the frames of `clip`. Any earlier staging of this connection is dropped.
    pub fn frame_writer(&self, clip: i64) -> Result<FrameWriter<'_>> {
        self.conn.execute_batch(
            "DROP TABLE IF EXISTS temp.staged_frames;
             DROP TABLE IF EXISTS temp.staged_faces;
             CREATE TEMP TABLE staged_frames (
                 idx INTEGER PRIMARY KEY, src_pts INTEGER NOT NULL, src_time REAL NOT NULL);
             CREATE TEMP TABLE staged_faces (
                 idx INTEGER PRIMARY KEY, found INTEGER NOT NULL, score REAL, open_right REAL,
                 open_left REAL, yaw REAL, pitch REAL, roll REAL, flags INTEGER NOT NULL, record TEXT);",
        )?;
        Ok(FrameWriter {
            cat: self,
            clip,
            buf: Vec::with_capacity(BATCH),
            faces: Vec::new(),
            staged: 0,
            faces_staged: 0,
            faces_only: false,
            face_models: None,
        })
    }

    /// Start replacing the face rows of an already decoded clip (`facereel faces`).
    pub(crate) fn face_writer(&self, clip: i64) -> Result<FrameWriter<'_>> {
        let status: String =
            self.conn
                .query_row("SELECT status FROM clips WHERE id = ?1", [clip], |r| {
                    r.get(0)
                })?;
        if status != "decoded" {
            bail!("clip {clip} is {status}: decode it first (`facereel decode {clip}`)");
        }
        let mut w = self.frame_writer(clip)?;
        w.faces_only = true;
        Ok(w)
    }

    /// Up to `limit` face rows of `clip` from frame `from` on.
    pub fn faces(&self, clip: i64, from: u32, limit: u32) -> Result<Vec<StoredFace>> {
        let mut st = self.conn.prepare(
            "SELECT clip_id, idx, found, record FROM faces WHERE clip_id = ?1 AND idx >= ?2 ORDER BY idx LIMIT ?3",
        )?;
        let rows = st.query_map(params![clip, from, limit], |r| {
            Ok((
                r.get::<_, i64>(0)?,
                r.get::<_, u32>(1)?,
                r.get::<_, bool>(2)?,
                r.get::<_, Option<String>>(3)?,
            ))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (clip_id, idx, found, record) = row?;
            let record = record.map(|j| serde_json::from_str(&j)).transpose()?;
            out.push(StoredFace {
                clip_id,
                idx,
                found,
                record,
            });
        }
        Ok(out)
    }

    /// Up to `limit` frames of `clip` from frame `from` on.
    pub fn frames(&self, clip: i64, from: u32, limit: u32) -> Result<Vec<StoredFrame>> {
        let mut st = self.conn.prepare(
            "SELECT f.clip_id, f.idx, f.src_pts, f.src_time, f.label, f.side, f.in_trim, f.excluded,
                    fa.found, fa.score, fa.open_right, fa.open_left, fa.yaw, fa.pitch, fa.roll, fa.flags
             FROM frames f LEFT JOIN faces fa ON fa.clip_id = f.clip_id AND fa.idx = f.idx
             WHERE f.clip_id = ?1 AND f.idx >= ?2 ORDER BY f.idx LIMIT ?3",
        )?;
        let rows = st.query_map(params![clip, from, limit], |r| {
            Ok(StoredFrame {
                clip_id: r.get(0)?,
                idx: r.get(1)?,
                src_pts: r.get(2)?,
                src_time: r.get(3)?,
                label: r.get(4)?,
                side: r.get(5)?,
                in_trim: r.get(6)?,
                excluded: r.get(7)?,
                face: match r.get::<_, Option<bool>>(8)? {
                    None => None,
                    Some(found) => Some(FaceSummary {
                        found,
                        score: r.get(9)?,
                        open_right: r.get(10)?,
                        open_left: r.get(11)?,
                        yaw: r.get(12)?,
                        pitch: r.get(13)?,
                        roll: r.get(14)?,
                        flags: r.get(15)?,
                    }),
                },
            })
        })?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }

    /// How many frames `clip` has stored.
    pub fn frame_count(&self, clip: i64) -> Result<u64> {
        Ok(self.conn.query_row(
            "SELECT count(*) FROM frames WHERE clip_id = ?1",
            [clip],
            |r| r.get::<_, i64>(0),
        )? as u64)
    }
}

impl FrameWriter<'_> {
    /// Stage one frame.
    pub fn push(&mut self, row: FrameRow) -> Result<()> {
        self.buf.push(row);
        if self.buf.len() >= BATCH {
            self.flush()?;
        }
        Ok(())
    }

    /// The face stage's result for frame `idx` (`None`: no face in it).
    pub fn push_face(&mut self, idx: u32, face: Option<FaceRecord>) -> Result<()> {
        self.faces.push((idx, face));
        if self.faces.len() >= BATCH {
            self.flush()?;
        }
        Ok(())
    }

    /// Which models made the faces (names and hashes), recorded on the clip.
    pub(crate) fn set_face_models(&mut self, models: String) {
        self.face_models = Some(models);
    }

    /// Frames staged so far.
    pub fn staged(&self) -> u64 {
        self.staged + self.buf.len() as u64
    }

    fn flush(&mut self) -> Result<()> {
        if self.buf.is_empty() && self.faces.is_empty() {
            return Ok(());
        }
        // TEMP tables live in the connection's own temp database: this takes
        // no lock on the catalog, so other writers are never blocked by it.
        let tx = self.cat.conn.unchecked_transaction()?;
        {
            let mut st = tx.prepare_cached(
                "INSERT INTO temp.staged_frames(idx, src_pts, src_time) VALUES (?1, ?2, ?3)",
            )?;
            for r in &self.buf {
                st.execute(params![r.idx, r.src_pts, r.src_time])?;
            }
            let mut st = tx.prepare_cached(
                "INSERT INTO temp.staged_faces(idx, found, score, open_right, open_left, yaw, pitch, roll, flags, record)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
            )?;
            for (idx, f) in &self.faces {
                match f {
                    Some(f) => st.execute(params![
                        idx,
                        true,
                        f.score,
                        f.openness_right,
                        f.openness_left,
                        f.pose.yaw,
                        f.pose.pitch,
                        f.pose.roll,
                        f.flags,
                        serde_json::to_string(f)?
                    ])?,
                    None => st.execute(params![
                        idx,
                        false,
                        None::<f64>,
                        None::<f64>,
                        None::<f64>,
                        None::<f64>,
                        None::<f64>,
                        None::<f64>,
                        0,
                        None::<String>
                    ])?,
                };
            }
        }
        tx.commit()?;
        self.staged += self.buf.len() as u64;
        self.faces_staged += self.faces.len() as u64;
        self.buf.clear();
        self.faces.clear();
        Ok(())
    }

    /// Move the staged rows into the catalog and mark the clip decoded, in
    /// one transaction. Frames take the clip's label, side, trim and
    /// exclusions as they are at this moment, so edits made meanwhile hold.
    /// A face writer replaces only the clip's face rows.
    pub fn commit(mut self) -> Result<u64> {
        self.flush()?;
        let clip = self.clip;
        let n = self.staged;
        let faces_only = self.faces_only;
        let record_models = self.faces_staged > 0 || faces_only;
        let face_models = self.face_models.clone();
        let who = super::current_user();
        self.cat.write(|tx| {
            let status: Option<String> = tx
                .query_row("SELECT status FROM clips WHERE id = ?1", [clip], |r| r.get(0))
                .optional()?;
            if status.is_none() {
                bail!("clip {clip} was removed while it was being decoded");
            }
            tx.execute("DELETE FROM faces WHERE clip_id = ?1", [clip])?;
            if faces_only {
                let orphans: i64 = tx.query_row(
                    "SELECT count(*) FROM temp.staged_faces s WHERE NOT EXISTS
                     (SELECT 1 FROM frames f WHERE f.clip_id = ?1 AND f.idx = s.idx)",
                    [clip],
                    |r| r.get(0),
                )?;
                if orphans > 0 {
                    bail!(
                        "clip {clip}: {orphans} face rows match no frame; decode it again \
                         (`facereel decode --force {clip}`)"
                    );
                }
            } else {
                tx.execute("DELETE FROM frames WHERE clip_id = ?1", [clip])?;
                tx.execute(
                    "INSERT INTO frames(clip_id, idx, src_pts, src_time, label, side)
                     SELECT c.id, s.idx, s.src_pts, s.src_time, c.label, c.side
                     FROM temp.staged_frames s, clips c WHERE c.id = ?1",
                    [clip],
                )?;
                clips::propagate_trim(tx, clip)?;
                clips::propagate_exclusions(tx, clip)?;
                tx.execute(
                    "UPDATE clips SET status = 'decoded', error = NULL, frame_count = ?1, claimed_by = NULL WHERE id = ?2",
                    params![n as i64, clip],
                )?;
                let old = status.as_deref();
                audit(tx, &who, Some(clip), "status", old, Some("decoded"))?;
            }
            tx.execute(
                "INSERT INTO faces(clip_id, idx, found, score, open_right, open_left, yaw, pitch, roll,
                                   flags, record)
                 SELECT ?1, idx, found, score, open_right, open_left, yaw, pitch, roll, flags, record
                 FROM temp.staged_faces",
                [clip],
            )?;
            if record_models {
                tx.execute(
                    "UPDATE clips SET face_models = ?1 WHERE id = ?2",
                    params![face_models, clip],
                )?;
            }
            clips::refresh_counts(tx, clip)
        })?;
        self.cat.conn.execute_batch(
            "DROP TABLE IF EXISTS temp.staged_frames; DROP TABLE IF EXISTS temp.staged_faces",
        )?;
        Ok(n)
    }
}

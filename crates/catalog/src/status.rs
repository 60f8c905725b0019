//! Bookkeeping: the coverage matrix actors x labels against the session plan.

use anyhow::Result;
use serde::Serialize;
use std::collections::BTreeMap;

use super::Catalog;

/// One actor x label cell of the coverage table.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct Cell {
    /// Clips.
    pub clips: u32,
    /// Usable frames (decoded, inside the trim, not excluded).
    pub frames: u64,
    /// Seconds of those clips.
    pub duration_s: f64,
    /// Takes still needed.
    pub missing: u32,
}

/// What `facereel status` shows: coverage of every actor x label, and the
/// clips' and frames' state.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Status {
    /// The catalog file.
    pub catalog: String,
    /// The label set's name.
    pub label_set: String,
    /// The label set's hash.
    pub label_set_hash: String,
    /// The session the coverage is for; `None` for all.
    pub session: Option<String>,
    /// Takes each actor needs of each label.
    pub min_takes: u32,
    /// The labels, in order.
    pub labels: Vec<String>,
    /// The actors, in order.
    pub actors: Vec<String>,
    /// actor -> label -> cell
    pub coverage: BTreeMap<String, BTreeMap<String, Cell>>,
    /// (actor, label, takes still needed)
    pub missing: Vec<(String, String, u32)>,
    /// Clips waiting to be decoded.
    pub clips_pending: u32,
    /// Clips decoded.
    pub clips_decoded: u32,
    /// Clips whose decode failed.
    pub clips_failed: u32,
    /// Usable frames (decoded, inside the trim, not excluded).
    pub frames: u64,
    /// Frames of the decoded clips, trimmed away and excluded ones included:
    /// what the face stage runs on.
    pub decoded_frames: u64,
    /// Frames the face stage has run on, and those with a face.
    pub face_frames: u64,
    /// See `face_frames`.
    pub faces_found: u64,
}

impl Catalog {
    /// Coverage of every actor x label, for one session or all of them.
    pub fn status(&self, session: Option<&str>, min_takes: Option<u32>) -> Result<Status> {
        let clips = self.clips(&Default::default())?;
        self.status_of(&clips, session, min_takes)
    }

    /// [`Catalog::status`] from the clip list the caller has already read
    /// (every clip, unfiltered), so that it is not read twice.
    pub fn status_of(
        &self,
        clips: &[super::Clip],
        session: Option<&str>,
        min_takes: Option<u32>,
    ) -> Result<Status> {
        let session_plan = match session {
            Some(s) => {
                let id = self.session_id(s)?;
                self.conn
                    .query_row("SELECT min_takes FROM sessions WHERE id = ?1", [id], |r| {
                        r.get(0)
                    })?
            }
            None => None,
        };
        let min_takes = match min_takes.or(session_plan) {
            Some(n) => n,
            None => self.min_takes()?,
        };
        let labels: Vec<String> = self.labels.names().iter().map(|s| s.to_string()).collect();
        let actors: Vec<String> = self.actors()?.into_iter().map(|a| a.name).collect();
        let mut coverage: BTreeMap<String, BTreeMap<String, Cell>> = actors
            .iter()
            .map(|a| {
                (
                    a.clone(),
                    labels
                        .iter()
                        .map(|l| (l.clone(), Cell::default()))
                        .collect(),
                )
            })
            .collect();
        let (mut pending, mut decoded, mut failed, mut frames) = (0, 0, 0, 0u64);
        let (mut face_frames, mut faces_found, mut decoded_frames) = (0u64, 0u64, 0u64);
        for c in clips {
            if session.is_some_and(|s| s != c.session) {
                continue;
            }
            match c.status.as_str() {
                "pending" => pending += 1,
                "decoded" => decoded += 1,
                _ => failed += 1,
            }
            frames += c.usable_frames as u64;
            if c.status == "decoded" {
                decoded_frames += c.frame_count as u64;
            }
            face_frames += c.face_frames as u64;
            faces_found += c.faces_found as u64;
            if let Some(cell) = coverage.get_mut(&c.actor).and_then(|m| m.get_mut(&c.label)) {
                cell.clips += 1;
                cell.frames += c.usable_frames as u64;
                cell.duration_s += if c.status == "decoded" {
                    c.usable_frames as f64 / 30.0
                } else {
                    c.duration_s
                };
            }
        }
        let mut missing = Vec::new();
        for (actor, row) in coverage.iter_mut() {
            for label in &labels {
                if let Some(cell) = row.get_mut(label) {
                    cell.missing = min_takes.saturating_sub(cell.clips);
                    if cell.missing > 0 {
                        missing.push((actor.clone(), label.clone(), cell.missing));
                    }
                }
            }
        }
        Ok(Status {
            catalog: self.path.display().to_string(),
            label_set: self.labels.name.clone(),
            label_set_hash: self.labels.hash(),
            session: session.map(str::to_string),
            min_takes,
            labels,
            actors,
            coverage,
            missing,
            clips_pending: pending,
            clips_decoded: decoded,
            clips_failed: failed,
            frames,
            decoded_frames,
            face_frames,
            faces_found,
        })
    }
}

//! Media files, clips, and the edits made to them (label, side, trim,
//! excluded ranges), each edit re-propagated to the clip's frames and recorded
//! in the audit table in the same transaction.

use anyhow::{anyhow, bail, Result};
use rusqlite::{params, OptionalExtension, Row};
use serde::Serialize;

use super::{audit, Catalog};
use facereel_core::labels::Side;
use facereel_media::Probe;

/// A video file the catalog knows, by content.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct MediaFile {
    /// Its row id.
    pub id: i64,
    /// SHA-256 of its content, hex.
    pub sha256: String,
    /// Where it was last found.
    pub path: String,
    /// Its size, bytes.
    pub size: i64,
    /// What FFmpeg said about it at import.
    pub probe: Probe,
    /// Modification time (ns since the epoch) when the content last matched
    /// `sha256`; `None` until the file was checked once.
    pub mtime_ns: Option<i64>,
}

/// A clip to register: a file (or a segment of it) with its actor, session and label.
#[derive(Clone, Debug)]
pub struct NewClip {
    /// SHA-256 of the file's content.
    pub sha256: String,
    /// The file.
    pub path: String,
    /// Its size, bytes.
    pub size: u64,
    /// What FFmpeg says about it.
    pub probe: Probe,
    /// The actor (created if new).
    pub actor: String,
    /// The session (created if new).
    pub session: String,
    /// A label of the catalog's label set.
    pub label: String,
    /// The side, for a sided label.
    pub side: Option<Side>,
    /// The take's name.
    pub take: String,
    /// Where the clip starts in the file, seconds.
    pub seg_from: f64,
    /// Where it ends; `None` at the file's end.
    pub seg_to: Option<f64>,
}

/// What registering a clip did.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "outcome", content = "clip_id")]
pub enum NewOutcome {
    /// A new clip, with its id.
    Added(i64),
    /// The same content and segment is already catalogued.
    AlreadyPresent(i64),
}

/// A clip: a file or a segment of it, with one label for every frame.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Clip {
    /// Its row id.
    pub id: i64,
    /// Its file's row id.
    pub file_id: i64,
    /// Its file's path.
    pub path: String,
    /// Its file's SHA-256.
    pub sha256: String,
    /// The actor.
    pub actor: String,
    /// The session.
    pub session: String,
    /// The label every frame carries.
    pub label: String,
    /// The side, for a sided label.
    pub side: Option<Side>,
    /// The take.
    pub take: String,
    /// Start in the file, seconds.
    pub seg_from: f64,
    /// End in the file; `None` at the file's end.
    pub seg_to: Option<f64>,
    /// First frame kept, when trimmed.
    pub trim_in: Option<u32>,
    /// Last frame kept, when trimmed.
    pub trim_out: Option<u32>,
    /// `pending`, `decoded` or `failed`.
    pub status: String,
    /// Why the last decode failed.
    pub error: Option<String>,
    /// Frames decoded at 30 fps.
    pub frame_count: u32,
    /// Frames inside the trim and outside every excluded range.
    pub usable_frames: u32,
    /// Seconds the clip covers: its decoded frames, or the file segment before decoding.
    pub duration_s: f64,
    /// Frames the face stage has run on, and those in which it found a face.
    pub face_frames: u32,
    /// See `face_frames`.
    pub faces_found: u32,
    /// Which models made the face rows.
    pub face_models: Option<String>,
}

/// Which clips `clips` lists; every field narrows.
#[derive(Clone, Debug, Default)]
pub struct ClipFilter {
    /// Only this actor's.
    pub actor: Option<String>,
    /// Only this session's.
    pub session: Option<String>,
    /// Only clips with this label.
    pub label: Option<String>,
    /// Only clips in this state.
    pub status: Option<String>,
    /// Only these ids; empty for any.
    pub ids: Vec<i64>,
}

/// A range of a clip's frames left out of exports and training.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Exclusion {
    /// Its row id.
    pub id: i64,
    /// The clip.
    pub clip_id: i64,
    /// First frame excluded.
    pub from: u32,
    /// Last frame excluded.
    pub to: u32,
    /// Why, in the user's words.
    pub reason: String,
}

/// One change to the catalog, as the audit trail keeps it.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct AuditRow {
    /// Its row id.
    pub id: i64,
    /// When (UTC, RFC 3339).
    pub at: String,
    /// The OS account that made it.
    pub who: String,
    /// The clip changed, if the change is about one.
    pub clip_id: Option<i64>,
    /// What changed (`label`, `trim`, ...).
    pub field: String,
    /// The value before.
    pub old: Option<String>,
    /// The value after.
    pub new: Option<String>,
}

const CLIP_SELECT: &str = "
    SELECT c.id, c.file_id, f.path, f.sha256, a.name, s.name, c.label, c.side, c.take,
           c.seg_from, c.seg_to, c.trim_in, c.trim_out, c.status, c.error, c.frame_count,
           c.usable_frames,
           f.probe,
           c.face_frames,
           c.faces_found,
           c.face_models
    FROM clips c
    JOIN media_files f ON f.id = c.file_id
    JOIN actors a ON a.id = c.actor_id
    JOIN sessions s ON s.id = c.session_id";

fn clip_from_row(r: &Row<'_>) -> rusqlite::Result<Clip> {
    let side: Option<String> = r.get(7)?;
    let seg_from: f64 = r.get(9)?;
    let seg_to: Option<f64> = r.get(10)?;
    let frame_count: u32 = r.get(15)?;
    let probe: String = r.get(17)?;
    let file_duration = serde_json::from_str::<Probe>(&probe)
        .map(|p| p.duration_s)
        .unwrap_or(0.0);
    let duration_s = if frame_count > 0 {
        frame_count as f64 / 30.0
    } else {
        (seg_to.unwrap_or(file_duration).min(file_duration) - seg_from).max(0.0)
    };
    Ok(Clip {
        id: r.get(0)?,
        file_id: r.get(1)?,
        path: r.get(2)?,
        sha256: r.get(3)?,
        actor: r.get(4)?,
        session: r.get(5)?,
        label: r.get(6)?,
        side: side.and_then(|s| Side::parse(&s).ok()),
        take: r.get(8)?,
        seg_from,
        seg_to,
        trim_in: r.get(11)?,
        trim_out: r.get(12)?,
        status: r.get(13)?,
        error: r.get(14)?,
        frame_count,
        usable_frames: r.get(16)?,
        duration_s,
        face_frames: r.get(18)?,
        faces_found: r.get(19)?,
        face_models: r.get(20)?,
    })
}

impl Catalog {
    /// Register a clip (and its file, if new) in one transaction. Checks the
    /// label, side, actor and session first, so nothing is written for a bad plan row.
    pub fn add_clip(&self, c: &NewClip) -> Result<NewOutcome> {
        self.labels.validate(&c.label, c.side)?;
        if let Some(to) = c.seg_to {
            if to <= c.seg_from {
                bail!("segment end {to}s is not after its start {}s", c.seg_from);
            }
        }
        if c.seg_from < 0.0 || c.seg_from >= c.probe.duration_s {
            bail!(
                "segment start {}s is outside the file (0 to {:.3}s)",
                c.seg_from,
                c.probe.duration_s
            );
        }
        let actor = self.actor_id(&c.actor)?;
        let session = self.session_id(&c.session)?;
        let who = super::current_user();
        self.write(|tx| {
            let file: Option<i64> = tx
                .query_row("SELECT id FROM media_files WHERE sha256 = ?1", [&c.sha256], |r| r.get(0))
                .optional()?;
            let file = match file {
                Some(id) => id,
                None => {
                    tx.execute(
                        "INSERT INTO media_files(sha256, path, size, probe) VALUES (?1, ?2, ?3, ?4)",
                        params![c.sha256, c.path, c.size as i64, serde_json::to_string(&c.probe)?],
                    )?;
                    tx.last_insert_rowid()
                }
            };
            let existing: Option<i64> = tx
                .query_row(
                    "SELECT id FROM clips WHERE file_id = ?1 AND seg_from = ?2 AND seg_to IS ?3",
                    params![file, c.seg_from, c.seg_to],
                    |r| r.get(0),
                )
                .optional()?;
            if let Some(id) = existing {
                return Ok(NewOutcome::AlreadyPresent(id));
            }
            tx.execute(
                "INSERT INTO clips(file_id, actor_id, session_id, label, side, take, seg_from, seg_to)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
                params![
                    file,
                    actor,
                    session,
                    c.label,
                    c.side.map(|s| s.as_str()),
                    c.take,
                    c.seg_from,
                    c.seg_to
                ],
            )?;
            let id = tx.last_insert_rowid();
            let desc = format!("{} {} {}", c.path, c.actor, c.label);
            audit(tx, &who, Some(id), "clip.add", None, Some(&desc))?;
            Ok(NewOutcome::Added(id))
        })
    }

    /// The clips `f` selects, by id.
    pub fn clips(&self, f: &ClipFilter) -> Result<Vec<Clip>> {
        let mut sql = format!("{CLIP_SELECT} WHERE 1 = 1");
        let mut args: Vec<rusqlite::types::Value> = Vec::new();
        let mut add = |cond: &str, v: rusqlite::types::Value| {
            args.push(v);
            sql.push_str(&format!(" AND {cond} ?{}", args.len()));
        };
        if let Some(a) = &f.actor {
            add("a.name =", a.clone().into());
        }
        if let Some(s) = &f.session {
            add("s.name =", s.clone().into());
        }
        if let Some(l) = &f.label {
            self.labels.get(l)?;
            add("c.label =", l.clone().into());
        }
        if let Some(st) = &f.status {
            if !["pending", "decoded", "failed"].contains(&st.as_str()) {
                bail!("unknown status {st:?}: use pending, decoded or failed");
            }
            add("c.status =", st.clone().into());
        }
        if !f.ids.is_empty() {
            let list: Vec<String> = f.ids.iter().map(|i| i.to_string()).collect();
            sql.push_str(&format!(" AND c.id IN ({})", list.join(",")));
        }
        sql.push_str(" ORDER BY c.id");
        let mut st = self.conn.prepare(&sql)?;
        let rows = st.query_map(rusqlite::params_from_iter(args), clip_from_row)?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }

    /// One clip; an error names a missing id.
    pub fn clip(&self, id: i64) -> Result<Clip> {
        self.conn
            .query_row(
                &format!("{CLIP_SELECT} WHERE c.id = ?1"),
                [id],
                clip_from_row,
            )
            .optional()?
            .ok_or_else(|| anyhow!("no clip {id}: `facereel clips` lists them"))
    }

    /// One file.
    pub fn file(&self, id: i64) -> Result<MediaFile> {
        let (sha256, path, size, probe, mtime_ns): (String, String, i64, String, Option<i64>) =
            self.conn
                .query_row(
                    "SELECT sha256, path, size, probe, mtime_ns FROM media_files WHERE id = ?1",
                    [id],
                    |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?)),
                )
                .optional()?
                .ok_or_else(|| anyhow!("no media file {id} in the catalog"))?;
        Ok(MediaFile {
            id,
            sha256,
            path,
            size,
            probe: serde_json::from_str(&probe)?,
            mtime_ns,
        })
    }

    /// Every file, by id.
    pub fn files(&self) -> Result<Vec<MediaFile>> {
        let ids: Vec<i64> = self
            .conn
            .prepare("SELECT id FROM media_files ORDER BY id")?
            .query_map([], |r| r.get(0))?
            .collect::<rusqlite::Result<_>>()?;
        ids.into_iter().map(|id| self.file(id)).collect()
    }

    /// Remember that file `id` had its imported content at modification
    /// time `mtime_ns`, so the next check need not hash it. A cache, not an
    /// edit: no audit row, and nothing is done on a read-only catalog.
    pub(crate) fn set_file_mtime(&self, id: i64, mtime_ns: i64) -> Result<()> {
        if self.read_only {
            return Ok(());
        }
        self.write(|tx| {
            tx.execute(
                "UPDATE media_files SET mtime_ns = ?1 WHERE id = ?2",
                params![mtime_ns, id],
            )?;
            Ok(())
        })
    }

    /// Point a file at a new path (after `relink` found it by hash).
    pub(crate) fn set_file_path(&self, id: i64, path: &str) -> Result<()> {
        let who = super::current_user();
        self.write(|tx| {
            let old: String =
                tx.query_row("SELECT path FROM media_files WHERE id = ?1", [id], |r| {
                    r.get(0)
                })?;
            tx.execute(
                "UPDATE media_files SET path = ?1 WHERE id = ?2",
                params![path, id],
            )?;
            audit(tx, &who, None, "file.path", Some(&old), Some(path))
        })
    }

    /// Change a clip's label (and side) and every frame of it, in one transaction.
    pub fn set_label(&self, clip: i64, label: &str, side: Option<Side>, who: &str) -> Result<()> {
        self.labels.validate(label, side)?;
        self.write(|tx| {
            let (old_label, old_side): (String, Option<String>) = tx
                .query_row("SELECT label, side FROM clips WHERE id = ?1", [clip], |r| {
                    Ok((r.get(0)?, r.get(1)?))
                })
                .optional()?
                .ok_or_else(|| anyhow!("no clip {clip}: `facereel clips` lists them"))?;
            let new_side = side.map(|s| s.as_str().to_string());
            if old_label == label && old_side == new_side {
                return Ok(());
            }
            tx.execute(
                "UPDATE clips SET label = ?1, side = ?2 WHERE id = ?3",
                params![label, new_side, clip],
            )?;
            tx.execute(
                "UPDATE frames SET label = ?1, side = ?2 WHERE clip_id = ?3",
                params![label, new_side, clip],
            )?;
            if old_label != label {
                audit(tx, who, Some(clip), "label", Some(&old_label), Some(label))?;
            }
            if old_side != new_side {
                audit(
                    tx,
                    who,
                    Some(clip),
                    "side",
                    old_side.as_deref(),
                    new_side.as_deref(),
                )?;
            }
            Ok(())
        })
    }

    /// Give a clip to another (registered) actor, in one transaction.
    pub fn set_actor(&self, clip: i64, actor: &str, who: &str) -> Result<()> {
        let actor_id = self.actor_id(actor)?;
        self.write(|tx| {
            let old: String = tx
                .query_row(
                    "SELECT a.name FROM clips c JOIN actors a ON a.id = c.actor_id WHERE c.id = ?1",
                    [clip],
                    |r| r.get(0),
                )
                .optional()?
                .ok_or_else(|| anyhow!("no clip {clip}: `facereel clips` lists them"))?;
            if old == actor {
                return Ok(());
            }
            tx.execute(
                "UPDATE clips SET actor_id = ?1 WHERE id = ?2",
                params![actor_id, clip],
            )?;
            audit(tx, who, Some(clip), "actor", Some(&old), Some(actor))
        })
    }

    /// Keep only frames `trim_in..=trim_out` of a clip (either end open with `None`).
    pub fn set_trim(
        &self,
        clip: i64,
        trim_in: Option<u32>,
        trim_out: Option<u32>,
        who: &str,
    ) -> Result<()> {
        if let (Some(a), Some(b)) = (trim_in, trim_out) {
            if b < a {
                bail!("trim out ({b}) is before trim in ({a})");
            }
        }
        self.write(|tx| {
            let (old_in, old_out): (Option<u32>, Option<u32>) = tx
                .query_row(
                    "SELECT trim_in, trim_out FROM clips WHERE id = ?1",
                    [clip],
                    |r| Ok((r.get(0)?, r.get(1)?)),
                )
                .optional()?
                .ok_or_else(|| anyhow!("no clip {clip}: `facereel clips` lists them"))?;
            tx.execute(
                "UPDATE clips SET trim_in = ?1, trim_out = ?2 WHERE id = ?3",
                params![trim_in, trim_out, clip],
            )?;
            propagate_trim(tx, clip)?;
            let show = |v: Option<u32>| v.map(|x| x.to_string()).unwrap_or_else(|| "-".into());
            if old_in != trim_in {
                audit(
                    tx,
                    who,
                    Some(clip),
                    "trim_in",
                    Some(&show(old_in)),
                    Some(&show(trim_in)),
                )?;
            }
            if old_out != trim_out {
                audit(
                    tx,
                    who,
                    Some(clip),
                    "trim_out",
                    Some(&show(old_out)),
                    Some(&show(trim_out)),
                )?;
            }
            Ok(())
        })
    }

    /// Exclude frames `from..=to` of a clip, with a reason.
    pub fn add_exclusion(
        &self,
        clip: i64,
        from: u32,
        to: u32,
        reason: &str,
        who: &str,
    ) -> Result<i64> {
        if to < from {
            bail!("excluded range ends ({to}) before it starts ({from})");
        }
        if reason.trim().is_empty() {
            bail!("give a reason for the exclusion (--reason), e.g. \"blink\"");
        }
        self.write(|tx| {
            self_clip_exists(tx, clip)?;
            tx.execute(
                "INSERT INTO exclusions(clip_id, from_idx, to_idx, reason) VALUES (?1, ?2, ?3, ?4)",
                params![clip, from, to, reason],
            )?;
            let id = tx.last_insert_rowid();
            propagate_exclusions(tx, clip)?;
            audit(
                tx,
                who,
                Some(clip),
                "exclude",
                None,
                Some(&format!("{from}-{to}: {reason}")),
            )?;
            Ok(id)
        })
    }

    /// Remove exclusion `id`, with an audit row.
    pub fn remove_exclusion(&self, id: i64, who: &str) -> Result<()> {
        self.write(|tx| {
            let (clip, from, to, reason): (i64, u32, u32, String) = tx
                .query_row(
                    "SELECT clip_id, from_idx, to_idx, reason FROM exclusions WHERE id = ?1",
                    [id],
                    |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)),
                )
                .optional()?
                .ok_or_else(|| anyhow!("no exclusion {id}"))?;
            tx.execute("DELETE FROM exclusions WHERE id = ?1", [id])?;
            propagate_exclusions(tx, clip)?;
            audit(
                tx,
                who,
                Some(clip),
                "exclude",
                Some(&format!("{from}-{to}: {reason}")),
                None,
            )
        })
    }

    /// One exclusion, if it exists.
    pub fn exclusion(&self, id: i64) -> Result<Option<Exclusion>> {
        Ok(self
            .conn
            .query_row(
                "SELECT id, clip_id, from_idx, to_idx, reason FROM exclusions WHERE id = ?1",
                [id],
                |r| {
                    Ok(Exclusion {
                        id: r.get(0)?,
                        clip_id: r.get(1)?,
                        from: r.get(2)?,
                        to: r.get(3)?,
                        reason: r.get(4)?,
                    })
                },
            )
            .optional()?)
    }

    /// A clip's exclusions, by first frame.
    pub fn exclusions(&self, clip: i64) -> Result<Vec<Exclusion>> {
        let mut st = self.conn.prepare(
            "SELECT id, clip_id, from_idx, to_idx, reason FROM exclusions WHERE clip_id = ?1 ORDER BY from_idx",
        )?;
        let rows = st.query_map([clip], |r| {
            Ok(Exclusion {
                id: r.get(0)?,
                clip_id: r.get(1)?,
                from: r.get(2)?,
                to: r.get(3)?,
                reason: r.get(4)?,
            })
        })?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }

    /// The newest `limit` audit rows, of one clip or all.
    pub fn audit_log(&self, clip: Option<i64>, limit: u32) -> Result<Vec<AuditRow>> {
        let mut st = self.conn.prepare(
            "SELECT id, at, who, clip_id, field, old, new FROM audit
             WHERE ?1 IS NULL OR clip_id = ?1 ORDER BY id DESC LIMIT ?2",
        )?;
        let rows = st.query_map(params![clip, limit], |r| {
            Ok(AuditRow {
                id: r.get(0)?,
                at: r.get(1)?,
                who: r.get(2)?,
                clip_id: r.get(3)?,
                field: r.get(4)?,
                old: r.get(5)?,
                new: r.get(6)?,
            })
        })?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }

    /// Put a clip back to `pending` with no frames (for `decode --force`).
    pub fn reset_clip(&self, clip: i64, who: &str) -> Result<()> {
        self.write(|tx| {
            let old: String =
                tx.query_row("SELECT status FROM clips WHERE id = ?1", [clip], |r| {
                    r.get(0)
                })?;
            tx.execute("DELETE FROM frames WHERE clip_id = ?1", [clip])?;
            tx.execute(
                "UPDATE clips SET status = 'pending', error = NULL, frame_count = 0 WHERE id = ?1",
                [clip],
            )?;
            refresh_counts(tx, clip)?;
            audit(tx, who, Some(clip), "status", Some(&old), Some("pending"))
        })
    }

    /// Claim `clip` for this process's decode, in one transaction: `false`
    /// when its status is no longer `status` (another decode finished it) or
    /// when another live decode holds it. A claim of a process that is gone
    /// (killed) is taken over.
    pub fn claim(&self, clip: i64, status: &str) -> Result<bool> {
        let me = claimant();
        self.write(|tx| {
            let row: Option<(String, Option<String>)> = tx
                .query_row(
                    "SELECT status, claimed_by FROM clips WHERE id = ?1",
                    [clip],
                    |r| Ok((r.get(0)?, r.get(1)?)),
                )
                .optional()?;
            let Some((now, holder)) = row else {
                return Ok(false);
            };
            if now != status {
                return Ok(false);
            }
            if let Some(h) = holder.filter(|h| *h != me) {
                if claimant_alive(&h) {
                    return Ok(false);
                }
            }
            tx.execute(
                "UPDATE clips SET claimed_by = ?1 WHERE id = ?2",
                params![me, clip],
            )?;
            Ok(true)
        })
    }

    /// Drop this process's claim on `clip` (after a decode that kept nothing).
    pub(crate) fn release_claim(&self, clip: i64) -> Result<()> {
        self.write(|tx| {
            tx.execute(
                "UPDATE clips SET claimed_by = NULL WHERE id = ?1 AND claimed_by = ?2",
                params![clip, claimant()],
            )?;
            Ok(())
        })
    }

    /// Record that decoding a clip failed; it keeps no frames.
    pub fn mark_failed(&self, clip: i64, error: &str) -> Result<()> {
        let who = super::current_user();
        self.write(|tx| {
            tx.execute("DELETE FROM frames WHERE clip_id = ?1", [clip])?;
            tx.execute(
                "UPDATE clips SET status = 'failed', error = ?1, frame_count = 0, claimed_by = NULL WHERE id = ?2",
                params![error, clip],
            )?;
            refresh_counts(tx, clip)?;
            audit(tx, &who, Some(clip), "status", None, Some("failed"))
        })
    }
}

/// This process, as a decode claim names it: host and process id.
fn claimant() -> String {
    format!("{} {}", host_name(), std::process::id())
}

fn host_name() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: gethostname writes at most `buf.len()` bytes into `buf`.
    let rc = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    if rc != 0 {
        return "localhost".into();
    }
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    String::from_utf8_lossy(&buf[..end]).into_owned()
}

/// Whether the process a claim names still runs. A claim from another host
/// cannot be checked and counts as live.
fn claimant_alive(claim: &str) -> bool {
    let Some((host, pid)) = claim.rsplit_once(' ') else {
        return false;
    };
    if host != host_name() {
        return true;
    }
    let Ok(pid) = pid.parse::<libc::pid_t>() else {
        return false;
    };
    // SAFETY: signal 0 only checks that the process exists.
    let rc = unsafe { libc::kill(pid, 0) };
    rc == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

fn self_clip_exists(tx: &rusqlite::Transaction<'_>, clip: i64) -> Result<()> {
    let n: i64 = tx.query_row("SELECT count(*) FROM clips WHERE id = ?1", [clip], |r| {
        r.get(0)
    })?;
    if n == 0 {
        bail!("no clip {clip}: `facereel clips` lists them");
    }
    Ok(())
}

pub(super) fn propagate_trim(tx: &rusqlite::Transaction<'_>, clip: i64) -> Result<()> {
    tx.execute(
        "UPDATE frames SET in_trim = (
             SELECT (c.trim_in IS NULL OR frames.idx >= c.trim_in) AND (c.trim_out IS NULL OR frames.idx <= c.trim_out)
             FROM clips c WHERE c.id = frames.clip_id)
         WHERE clip_id = ?1",
        [clip],
    )?;
    refresh_counts(tx, clip)
}

/// Take a clip's counts again (usable frames, face records, faces found) in
/// the transaction that changed its frames or faces; the clip list reads them
/// from the clip's row.
pub(super) fn refresh_counts(tx: &rusqlite::Transaction<'_>, clip: i64) -> Result<()> {
    tx.execute(
        "UPDATE clips SET
             usable_frames = (SELECT count(*) FROM frames f
                              WHERE f.clip_id = ?1 AND f.in_trim = 1 AND f.excluded = 0),
             face_frames = (SELECT count(*) FROM faces fa WHERE fa.clip_id = ?1),
             faces_found = (SELECT count(*) FROM faces fa WHERE fa.clip_id = ?1 AND fa.found = 1)
         WHERE id = ?1",
        [clip],
    )?;
    Ok(())
}

pub(super) fn propagate_exclusions(tx: &rusqlite::Transaction<'_>, clip: i64) -> Result<()> {
    tx.execute(
        "UPDATE frames SET excluded = EXISTS (
             SELECT 1 FROM exclusions e WHERE e.clip_id = frames.clip_id AND frames.idx BETWEEN e.from_idx AND e.to_idx)
         WHERE clip_id = ?1",
        [clip],
    )?;
    refresh_counts(tx, clip)
}

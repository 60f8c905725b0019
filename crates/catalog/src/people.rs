//! Actors and capture sessions.

use anyhow::{anyhow, bail, Result};
use rusqlite::{params, OptionalExtension};
use serde::Serialize;

use super::{audit, Catalog};

/// An actor.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Actor {
    /// Its row id.
    pub id: i64,
    /// The name clips name.
    pub name: String,
    /// Free notes.
    pub notes: String,
    /// Clips of the actor.
    pub clips: i64,
}

/// A recording session.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Session {
    /// Its row id.
    pub id: i64,
    /// The name clips name.
    pub name: String,
    /// The day it was recorded (free text).
    pub date: String,
    /// Free notes.
    pub notes: String,
    /// Takes each actor needs of each label here; `None` for the catalog's default.
    pub min_takes: Option<u32>,
    /// Clips of the session.
    pub clips: i64,
}

/// Names end up in file paths of exports and in plans typed by hand: keep them plain.
pub(crate) fn check_name(kind: &str, name: &str) -> Result<()> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && name
            .chars()
            .all(|c| c.is_alphanumeric() || matches!(c, '-' | '_' | '.'))
        && !name.starts_with('.');
    if !ok {
        bail!("invalid {kind} name {name:?}: use 1-64 letters, digits, '-', '_' or '.', not starting with '.'");
    }
    Ok(())
}

/// The error for a name that is not registered: the command that registers
/// it, quoted for a shell, when `add` would take the name; else why not.
fn unknown_hint(kind: &str, how: &str, name: &str) -> anyhow::Error {
    let shown = facereel_core::text::terminal_safe(name);
    match check_name(kind, name) {
        Ok(()) => anyhow!(
            "unknown {kind} {shown:?}: {how} {}`",
            facereel_core::text::shell_quote(name)
        ),
        Err(_) => anyhow!(
            "unknown {kind} {shown:?}, and it cannot be registered under that name: {kind} \
             names are 1-64 letters, digits, '-', '_' or '.', not starting with '.'; rename \
             the file or give --{kind}"
        ),
    }
}

impl Catalog {
    /// Register an actor, with an audit row; returns its id.
    pub fn add_actor(&self, name: &str, notes: &str) -> Result<i64> {
        check_name("actor", name)?;
        let who = super::current_user();
        self.write(|tx| {
            let exists: Option<i64> = tx
                .query_row("SELECT id FROM actors WHERE name = ?1", [name], |r| {
                    r.get(0)
                })
                .optional()?;
            if exists.is_some() {
                bail!("actor {name:?} already exists");
            }
            tx.execute(
                "INSERT INTO actors(name, notes) VALUES (?1, ?2)",
                params![name, notes],
            )?;
            let id = tx.last_insert_rowid();
            audit(tx, &who, None, "actor.add", None, Some(name))?;
            Ok(id)
        })
    }

    /// Every actor, by name.
    pub fn actors(&self) -> Result<Vec<Actor>> {
        let mut st = self.conn.prepare(
            "SELECT a.id, a.name, a.notes, (SELECT count(*) FROM clips c WHERE c.actor_id = a.id)
             FROM actors a ORDER BY a.name",
        )?;
        let rows = st.query_map([], |r| {
            Ok(Actor {
                id: r.get(0)?,
                name: r.get(1)?,
                notes: r.get(2)?,
                clips: r.get(3)?,
            })
        })?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }

    /// The id of a registered actor; the error says how to register one.
    pub fn actor_id(&self, name: &str) -> Result<i64> {
        self.conn
            .query_row("SELECT id FROM actors WHERE name = ?1", [name], |r| {
                r.get(0)
            })
            .optional()?
            .ok_or_else(|| unknown_hint("actor", "register it with `facereel actor add", name))
    }

    /// Register a session, with an audit row; returns its id.
    pub fn add_session(
        &self,
        name: &str,
        date: &str,
        notes: &str,
        min_takes: Option<u32>,
    ) -> Result<i64> {
        check_name("session", name)?;
        let who = super::current_user();
        self.write(|tx| {
            let exists: Option<i64> = tx
                .query_row("SELECT id FROM sessions WHERE name = ?1", [name], |r| {
                    r.get(0)
                })
                .optional()?;
            if exists.is_some() {
                bail!("session {name:?} already exists");
            }
            tx.execute(
                "INSERT INTO sessions(name, date, notes, min_takes) VALUES (?1, ?2, ?3, ?4)",
                params![name, date, notes, min_takes],
            )?;
            let id = tx.last_insert_rowid();
            audit(tx, &who, None, "session.add", None, Some(name))?;
            Ok(id)
        })
    }

    /// Every session, by name.
    pub fn sessions(&self) -> Result<Vec<Session>> {
        let mut st = self.conn.prepare(
            "SELECT s.id, s.name, s.date, s.notes, s.min_takes,
                    (SELECT count(*) FROM clips c WHERE c.session_id = s.id)
             FROM sessions s ORDER BY s.date, s.name",
        )?;
        let rows = st.query_map([], |r| {
            Ok(Session {
                id: r.get(0)?,
                name: r.get(1)?,
                date: r.get(2)?,
                notes: r.get(3)?,
                min_takes: r.get(4)?,
                clips: r.get(5)?,
            })
        })?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }

    /// A session's id; the error says how to register an unknown one.
    pub fn session_id(&self, name: &str) -> Result<i64> {
        self.conn
            .query_row("SELECT id FROM sessions WHERE name = ?1", [name], |r| {
                r.get(0)
            })
            .optional()?
            .ok_or_else(|| unknown_hint("session", "create it with `facereel session add", name))
    }
}

//! The catalog: one SQLite file holding actors, sessions, clips, frames,
//! labels and the audit trail; this is the only crate that speaks SQL. Its
//! [`ingest`] module fills it: importing files as clips and decoding them
//! through the media and face stages.
//!
//! Concurrency: WAL journal and a busy timeout, so a TUI, a decode and a CLI
//! edit can share one catalog; every write is one `BEGIN IMMEDIATE`
//! transaction, so writers queue instead of failing on lock upgrades.

#![warn(missing_docs)]

mod clips;
pub mod eval_runs;
mod export_queries;
mod frames;
pub mod ingest;
mod neutrals;
mod people;
pub mod schema;
mod status;

pub use clips::{AuditRow, Clip, ClipFilter, Exclusion, MediaFile, NewClip, NewOutcome};
pub use eval_runs::{EvalRun, NewEvalRun, StoredPrediction};
pub use frames::{FaceSummary, FrameRow, FrameWriter, StoredFace, StoredFrame};
pub use neutrals::{NeutralMethod, NewNeutral, StoredNeutral};
pub use people::{Actor, Session};
pub use status::{Cell, Status};

use anyhow::{anyhow, bail, Context, Result};
use rusqlite::{params, Connection, OpenFlags, OptionalExtension, TransactionBehavior};
use std::path::{Path, PathBuf};
use std::time::Duration;

use facereel_core::labels::LabelSet;

/// How long a writer waits for another writer before giving up.
const BUSY_TIMEOUT: Duration = Duration::from_secs(30);

/// An open catalog file: one SQLite connection, and the label set the
/// catalog was made with.
pub struct Catalog {
    conn: Connection,
    path: PathBuf,
    labels: LabelSet,
    read_only: bool,
}

/// `PRAGMA application_id` of a facereel catalog ("FREL"): with the schema
/// version, it is how a catalog is told from any other SQLite file.
pub(crate) const APPLICATION_ID: i32 = 0x4652_454C;

/// The last schema version written before catalogs carried [`APPLICATION_ID`];
/// such a catalog is known by its `meta` table's label set instead.
const LAST_UNSTAMPED_VERSION: u32 = 4;

impl Catalog {
    /// Create a new catalog using `labels`. Refuses to touch an existing file.
    pub fn create(path: &Path, labels: &LabelSet) -> Result<Catalog> {
        if path.exists() || path.is_symlink() {
            bail!(
                "{} already exists; use it with --db, or choose another path",
                path.display()
            );
        }
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            if !dir.is_dir() {
                bail!(
                    "cannot create catalog {}: the folder {} does not exist; create it first \
                     (mkdir -p {})",
                    path.display(),
                    dir.display(),
                    facereel_core::text::shell_quote(&dir.display().to_string())
                );
            }
        }
        let conn = Connection::open_with_flags(
            path,
            OpenFlags::SQLITE_OPEN_READ_WRITE
                | OpenFlags::SQLITE_OPEN_CREATE
                | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )
        .map_err(|e| in_words(e.into(), path))?;
        let made = (|| -> Result<()> {
            configure(&conn)?;
            migrate(&conn, schema::CURRENT)?;
            conn.execute_batch("BEGIN IMMEDIATE")?;
            let set = |k: &str, v: &str| {
                conn.execute(
                    "INSERT OR REPLACE INTO meta(key, value) VALUES (?1, ?2)",
                    params![k, v],
                )
            };
            set("label_set.name", &labels.name)?;
            set("label_set.hash", &labels.hash())?;
            set("label_set.json", &labels.canonical_json())?;
            set("plan.min_takes", "1")?;
            conn.execute_batch("COMMIT")?;
            Ok(())
        })();
        made.map_err(|e| in_words(e, path))?;
        Ok(Catalog {
            conn,
            path: path.to_path_buf(),
            labels: labels.clone(),
            read_only: false,
        })
    }

    /// Open an existing catalog to write to it. A catalog at an older schema
    /// version is backed up next to itself (`VACUUM INTO`) and then migrated.
    /// A file that is not a catalog is refused before anything is written to it.
    pub fn open(path: &Path) -> Result<Catalog> {
        if let Some(why) = path.exists().then(|| not_writable(path)).flatten() {
            // Said only of a catalog: anything else gets the reader's refusal.
            drop(Self::open_read(path)?);
            bail!(
                "catalog {} cannot be written: {why}. Commands that only read work; to change \
                 it, copy it to a writable folder (`facereel --db {} backup COPY.db`) or fix \
                 its permissions",
                path.display(),
                facereel_core::text::shell_quote(&path.display().to_string())
            );
        }
        let flags = OpenFlags::SQLITE_OPEN_READ_WRITE | OpenFlags::SQLITE_OPEN_NO_MUTEX;
        let conn = open_existing(path, flags)?;
        let version = identify(&conn, path)?;
        let opened = (|| -> Result<()> {
            configure(&conn)?;
            if version < schema::CURRENT {
                let backup = backup_path(path, version);
                backup_to(&conn, &backup).with_context(|| {
                    format!("backing up before the upgrade to {}", backup.display())
                })?;
                migrate(&conn, schema::CURRENT)
                    .with_context(|| format!("cannot upgrade catalog {}", path.display()))?;
                eprintln!(
                    "note: catalog {} upgraded from schema v{version} to v{}; the old one is kept as {}",
                    path.display(),
                    schema::CURRENT,
                    backup.display()
                );
            }
            Ok(())
        })();
        opened.map_err(|e| in_words(e, path))?;
        Self::finish_open(conn, path, false)
    }

    /// Open an existing catalog to read it only: nothing is created, migrated
    /// or changed, and a catalog on read-only media (or in a read-only
    /// folder) can be read. A catalog at an older schema version is refused
    /// with the command that upgrades it.
    pub fn open_read(path: &Path) -> Result<Catalog> {
        let flags = OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX;
        let mut conn = open_existing(path, flags)?;
        let version = match identify(&conn, path) {
            Ok(v) => v,
            // A WAL catalog whose folder is read-only and which has no
            // shared-memory file cannot be read in the usual way; nobody can be
            // writing to it, so it is read as immutable.
            Err(e) if needs_immutable(&e) => {
                conn = open_immutable(path)?;
                identify(&conn, path)?
            }
            Err(e) => return Err(e),
        };
        if version < schema::CURRENT {
            bail!(
                "catalog {} has schema version {version}, older than this facereel's ({}); \
                 run `facereel --db {} migrate` (it backs the catalog up first), or any command \
                 that writes",
                path.display(),
                schema::CURRENT,
                facereel_core::text::shell_quote(&path.display().to_string())
            );
        }
        conn.busy_timeout(BUSY_TIMEOUT)
            .map_err(|e| in_words(e.into(), path))?;
        Self::finish_open(conn, path, true)
    }

    fn finish_open(conn: Connection, path: &Path, read_only: bool) -> Result<Catalog> {
        let json: String = conn
            .query_row(
                "SELECT value FROM meta WHERE key = 'label_set.json'",
                [],
                |r| r.get(0),
            )
            .optional()
            .map_err(|e| in_words(e.into(), path))?
            .ok_or_else(|| {
                anyhow!(
                    "{} is not a facereel catalog (no label set)",
                    path.display()
                )
            })?;
        let labels = LabelSet::from_json_value(serde_json::from_str(&json)?)
            .with_context(|| format!("the label set stored in {} is invalid", path.display()))?;
        Ok(Catalog {
            conn,
            path: path.to_path_buf(),
            labels,
            read_only,
        })
    }

    /// Whether this catalog was opened read-only ([`Catalog::open_read`]).
    pub fn is_read_only(&self) -> bool {
        self.read_only
    }

    /// Write a consistent copy of the catalog to `dest` (SQLite's `VACUUM
    /// INTO`); works on a read-only catalog too. `dest` must not exist.
    pub fn backup(&self, dest: &Path) -> Result<()> {
        if dest.exists() || dest.is_symlink() {
            bail!(
                "{} already exists: give a new file name for the backup",
                dest.display()
            );
        }
        backup_to(&self.conn, dest).map_err(|e| in_words(e, dest))
    }

    /// SQLite's own check of the file (`PRAGMA integrity_check`): the problems it lists.
    pub fn integrity_check(&self) -> Result<Vec<String>> {
        let mut st = self.conn.prepare("PRAGMA integrity_check")?;
        let rows: Vec<String> = st
            .query_map([], |r| r.get(0))?
            .collect::<rusqlite::Result<_>>()?;
        Ok(rows.into_iter().filter(|r| r != "ok").collect())
    }

    /// The catalog file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Its label set.
    pub fn labels(&self) -> &LabelSet {
        &self.labels
    }

    /// SQLite's `data_version`: it changes when another connection commits,
    /// so a long-lived view knows when to reload.
    pub fn data_version(&self) -> Result<i64> {
        Ok(self
            .conn
            .query_row("PRAGMA data_version", [], |r| r.get(0))?)
    }

    /// The schema version the file is at.
    pub fn schema_version(&self) -> Result<u32> {
        Ok(self
            .conn
            .query_row("PRAGMA user_version", [], |r| r.get(0))?)
    }

    /// A value of the catalog's `meta` table.
    pub fn meta(&self, key: &str) -> Result<Option<String>> {
        Ok(self
            .conn
            .query_row("SELECT value FROM meta WHERE key = ?1", [key], |r| r.get(0))
            .optional()?)
    }

    /// Default number of takes each actor needs of each label.
    pub fn min_takes(&self) -> Result<u32> {
        Ok(self
            .meta("plan.min_takes")?
            .and_then(|v| v.parse().ok())
            .unwrap_or(1))
    }

    /// Set the default number of takes, with an audit row.
    pub fn set_min_takes(&self, n: u32, who: &str) -> Result<()> {
        self.write(|tx| {
            let old: Option<String> = tx
                .query_row(
                    "SELECT value FROM meta WHERE key = 'plan.min_takes'",
                    [],
                    |r| r.get(0),
                )
                .optional()?;
            tx.execute(
                "INSERT OR REPLACE INTO meta(key, value) VALUES ('plan.min_takes', ?1)",
                [n.to_string()],
            )?;
            audit(
                tx,
                who,
                None,
                "plan.min_takes",
                old.as_deref(),
                Some(&n.to_string()),
            )
        })
    }

    /// Replace the catalog's label set with `new`, in one transaction with an
    /// audit row (old and new hash). Refused, with nothing changed, when its
    /// keys break the TUI's rules or a clip holds a label the new set lacks
    /// or holds with another sidedness.
    pub fn set_label_set(&mut self, new: &LabelSet, who: &str) -> Result<()> {
        new.check_keys()?;
        let old_hash = self.labels.hash();
        self.write(|tx| {
            let used: Vec<(String, bool, i64)> = tx
                .prepare(
                    "SELECT label, side IS NOT NULL, count(*) FROM clips GROUP BY label, side IS NOT NULL",
                )?
                .query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))?
                .collect::<rusqlite::Result<_>>()?;
            for (label, sided, n) in &used {
                let l = new.get(label).with_context(|| {
                    format!("{n} clip(s) are labelled {label:?}: relabel them first (`facereel label`)")
                })?;
                if l.sided != *sided {
                    bail!(
                        "{n} clip(s) are labelled {label:?} {}, but the new set's {label:?} is {}",
                        if *sided { "with a side" } else { "without a side" },
                        if l.sided { "sided" } else { "not sided" }
                    );
                }
            }
            let set = |k: &str, v: &str| {
                tx.execute(
                    "INSERT OR REPLACE INTO meta(key, value) VALUES (?1, ?2)",
                    params![k, v],
                )
            };
            set("label_set.name", &new.name)?;
            set("label_set.hash", &new.hash())?;
            set("label_set.json", &new.canonical_json())?;
            audit(tx, who, None, "label_set", Some(&old_hash), Some(&new.hash()))
        })?;
        self.labels = new.clone();
        Ok(())
    }

    /// Run `f` in one immediate write transaction.
    fn write<T>(&self, f: impl FnOnce(&rusqlite::Transaction<'_>) -> Result<T>) -> Result<T> {
        let tx = rusqlite::Transaction::new_unchecked(&self.conn, TransactionBehavior::Immediate)
            .map_err(busy_hint)?;
        let out = f(&tx)?;
        tx.commit().map_err(busy_hint)?;
        Ok(out)
    }
}

fn busy_hint(e: rusqlite::Error) -> anyhow::Error {
    match e.sqlite_error_code() {
        Some(rusqlite::ErrorCode::DatabaseBusy) | Some(rusqlite::ErrorCode::DatabaseLocked) => {
            anyhow!(
                "the catalog stayed locked by another writer for {}s; try again when it finishes",
                BUSY_TIMEOUT.as_secs()
            )
        }
        _ => e.into(),
    }
}

/// Open a file that must already exist, as SQLite, with `flags` (never `CREATE`).
fn open_existing(path: &Path, flags: OpenFlags) -> Result<Connection> {
    match std::fs::metadata(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => bail!(
            "no catalog at {}: run `facereel init` first, or point --db / FACEREEL_DB at one",
            path.display()
        ),
        Err(e) => bail!("cannot read catalog {}: {e}", path.display()),
        Ok(m) if m.is_dir() => bail!(
            "{} is a folder, not a catalog file: point --db at the catalog file (e.g. {})",
            path.display(),
            path.join("facereel.db").display()
        ),
        Ok(_) => {}
    }
    Connection::open_with_flags(path, flags).map_err(|e| in_words(e.into(), path))
}

/// Read-only and immutable: SQLite takes no locks and reads no WAL.
fn open_immutable(path: &Path) -> Result<Connection> {
    let uri = format!("file:{}?immutable=1", uri_path(path));
    Connection::open_with_flags(
        uri,
        OpenFlags::SQLITE_OPEN_READ_ONLY
            | OpenFlags::SQLITE_OPEN_URI
            | OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )
    .map_err(|e| in_words(e.into(), path))
}

/// A path as the path part of a `file:` URI: absolute, with `%`, `?` and `#` escaped.
fn uri_path(path: &Path) -> String {
    let abs = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
    let mut out = String::new();
    for b in abs.as_os_str().as_encoded_bytes() {
        match b {
            b'%' | b'?' | b'#' => out.push_str(&format!("%{b:02X}")),
            b if b.is_ascii() && !b.is_ascii_control() => out.push(*b as char),
            b => out.push_str(&format!("%{b:02X}")),
        }
    }
    out
}

fn needs_immutable(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<rusqlite::Error>().is_some_and(|s| {
            matches!(
                s.sqlite_error_code(),
                Some(rusqlite::ErrorCode::CannotOpen) | Some(rusqlite::ErrorCode::ReadOnly)
            )
        })
    })
}

/// The schema version of the catalog behind `conn`, read without writing
/// anything; an error naming `path` when it is not a facereel catalog.
fn identify(conn: &Connection, path: &Path) -> Result<u32> {
    let read = || -> rusqlite::Result<(i32, u32, i64, Vec<String>)> {
        let app: i32 = conn.query_row("PRAGMA application_id", [], |r| r.get(0))?;
        let version: u32 = conn.query_row("PRAGMA user_version", [], |r| r.get(0))?;
        let pages: i64 = conn.query_row("PRAGMA page_count", [], |r| r.get(0))?;
        let tables = conn
            .prepare("SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name")?
            .query_map([], |r| r.get(0))?
            .collect::<rusqlite::Result<Vec<String>>>()?;
        Ok((app, version, pages, tables))
    };
    let (app, version, pages, tables) = read().map_err(|e| in_words(e.into(), path))?;
    if app == APPLICATION_ID {
        if version > schema::CURRENT {
            bail!(
                "catalog {} has schema version {version}, newer than this facereel ({}); \
                 upgrade facereel",
                path.display(),
                schema::CURRENT
            );
        }
        return Ok(version);
    }
    if pages == 0 {
        bail!(
            "{} is an empty file, not a facereel catalog; it was left as it is. \
             `facereel init` makes a catalog at a path that does not exist yet",
            path.display()
        );
    }
    let legacy = app == 0
        && (1..=LAST_UNSTAMPED_VERSION).contains(&version)
        && tables.iter().any(|t| t == "meta")
        && conn
            .query_row(
                "SELECT count(*) FROM meta WHERE key = 'label_set.json'",
                [],
                |r| r.get::<_, i64>(0),
            )
            .unwrap_or(0)
            == 1;
    if legacy {
        return Ok(version);
    }
    let shown: Vec<&str> = tables.iter().take(8).map(String::as_str).collect();
    bail!(
        "{} is not a facereel catalog (an SQLite file with application_id {app:#x}, \
         user_version {version}, tables: {}{}); it was left as it is: point --db at a \
         catalog, or `facereel init` a new one at another path",
        path.display(),
        if shown.is_empty() {
            "none".to_string()
        } else {
            facereel_core::text::terminal_safe(&shown.join(", "))
        },
        if tables.len() > shown.len() {
            ", ..."
        } else {
            ""
        }
    )
}

/// Where the copy made before a migration from `version` goes: beside the
/// catalog, never over an earlier copy.
fn backup_path(path: &Path, version: u32) -> PathBuf {
    let base = format!("{}.v{version}.bak", path.display());
    let mut candidate = PathBuf::from(&base);
    let mut n = 1;
    while candidate.exists() {
        n += 1;
        candidate = PathBuf::from(format!("{base}.{n}"));
    }
    candidate
}

fn backup_to(conn: &Connection, dest: &Path) -> Result<()> {
    let dest_str = dest
        .to_str()
        .ok_or_else(|| anyhow!("{}: the backup path must be UTF-8", dest.display()))?;
    conn.execute("VACUUM INTO ?1", [dest_str])?;
    Ok(())
}

/// An SQLite or IO error (anywhere in `e`'s chain) said in words, naming
/// `path`, with what to do. Other errors come back as they are.
pub fn in_words(e: anyhow::Error, path: &Path) -> anyhow::Error {
    if e.downcast_ref::<Explained>().is_some() {
        return e;
    }
    match explain(&e, path) {
        Some(words) => e.context(Explained(words)),
        None => e,
    }
}

/// An error's chain as one line (`a: b: c`, like `{:#}`), with SQLite's own
/// errors as their message alone (without "Error code N") once words for
/// them come before.
pub fn error_text(e: &anyhow::Error) -> String {
    let explained = e.downcast_ref::<Explained>().is_some();
    let mut parts: Vec<String> = Vec::new();
    for cause in e.chain() {
        let text = match cause.downcast_ref::<rusqlite::Error>() {
            Some(rusqlite::Error::SqliteFailure(f, msg)) if explained => {
                let m = msg.clone().unwrap_or_else(|| format!("{:?}", f.code));
                // Its source repeats it with the code number: stop here.
                parts.push(format!("SQLite: {m}"));
                break;
            }
            _ => cause.to_string(),
        };
        // anyhow repeats a source's text in some wrappers: show it once.
        if parts.last() != Some(&text) {
            parts.push(text);
        }
    }
    parts.join(": ")
}

/// The words [`in_words`] put on an error, so they are put on once.
#[derive(Debug)]
struct Explained(String);

impl std::fmt::Display for Explained {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// The words [`in_words`] adds, when it knows the error.
pub fn explain(e: &anyhow::Error, path: &Path) -> Option<String> {
    use rusqlite::ErrorCode as C;
    let p = path.display();
    for cause in e.chain() {
        if let Some(s) = cause.downcast_ref::<rusqlite::Error>() {
            let Some(code) = s.sqlite_error_code() else {
                continue;
            };
            let words = match code {
                C::ReadOnly => format!(
                    "catalog {p} cannot be written: the file or its folder is read-only (or on \
                     read-only media). Commands that only read work; to change it, copy it to a \
                     writable folder (with `facereel --db {p} backup COPY.db`) or fix its permissions"
                ),
                C::DiskFull => format!(
                    "the disk holding catalog {p} (or the temporary folder) is full; nothing of \
                     this command was kept. Free some space and run it again"
                ),
                C::NotADatabase => format!(
                    "{p} is not a SQLite database, so not a facereel catalog; it was left as it \
                     is: point --db at a catalog"
                ),
                C::DatabaseCorrupt => format!(
                    "catalog {p} is damaged. Check it with `sqlite3 {p} 'PRAGMA integrity_check'`, \
                     and go back to a backup (`facereel backup` makes one; an upgrade leaves \
                     {p}.vN.bak); `sqlite3 {p} .recover` may save the rest"
                ),
                C::CannotOpen => match path.parent().filter(|d| !d.as_os_str().is_empty()) {
                    Some(d) if !d.is_dir() => format!(
                        "cannot open catalog {p}: the folder {} does not exist; check --db / \
                         FACEREEL_DB",
                        d.display()
                    ),
                    _ if path.is_dir() => {
                        format!("{p} is a folder, not a catalog file: check --db / FACEREEL_DB")
                    }
                    _ => format!(
                        "cannot open catalog {p} (or the -wal and -shm files SQLite keeps beside \
                         it): check the permissions of the file and its folder, and that the \
                         folder is writable or the catalog is not in use"
                    ),
                },
                C::SystemIoFailure if disk_nearly_full(path) => format!(
                    "the disk holding catalog {p} is full (SQLite could not grow its files); \
                     nothing of this command was kept. Free some space and run it again"
                ),
                C::SystemIoFailure => format!(
                    "reading or writing catalog {p} failed at the disk (IO error); check the \
                     disk and `sqlite3 {p} 'PRAGMA integrity_check'`"
                ),
                C::PermissionDenied => {
                    format!("no permission to open catalog {p}: check its owner and mode")
                }
                _ => continue,
            };
            return Some(words);
        }
        if let Some(io) = cause.downcast_ref::<std::io::Error>() {
            if let Some(words) = io_words(io) {
                return Some(words);
            }
        }
    }
    None
}

/// Why the catalog at `path` cannot be written (the file, or its folder,
/// where SQLite keeps the -wal and -shm files), if it cannot.
fn not_writable(path: &Path) -> Option<String> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    for (what, p) in [("the file", path), ("its folder", dir)] {
        let c = std::ffi::CString::new(p.as_os_str().as_encoded_bytes()).ok()?;
        // SAFETY: access() only reads the C string.
        if unsafe { libc::access(c.as_ptr(), libc::W_OK) } != 0 {
            let e = std::io::Error::last_os_error();
            let why = match e.raw_os_error() {
                Some(libc::EROFS) => "it is on read-only media (a read-only file system)".into(),
                Some(libc::EACCES) | Some(libc::EPERM) => format!("{what} is read-only"),
                _ => format!("{what}: {e}"),
            };
            return Some(why);
        }
    }
    None
}

/// Whether the file system holding `path` has under 1 MiB free.
fn disk_nearly_full(path: &Path) -> bool {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let Ok(c) = std::ffi::CString::new(dir.as_os_str().as_encoded_bytes()) else {
        return false;
    };
    // SAFETY: statvfs only writes into `s`; `c` is a valid C string.
    let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
    if unsafe { libc::statvfs(c.as_ptr(), &mut s) } != 0 {
        return false;
    }
    (s.f_bavail as u64).saturating_mul(s.f_frsize as u64) < 1 << 20
}

/// An IO error's cause in words, for the errors a user can act on.
pub(crate) fn io_words(io: &std::io::Error) -> Option<String> {
    use std::io::ErrorKind as K;
    Some(match io.kind() {
        K::StorageFull => "the disk is full: free some space and run the command again".into(),
        K::ReadOnlyFilesystem => "the file system is read-only: write to another folder".into(),
        K::PermissionDenied => {
            "permission denied: check the owner and mode of the file and its folder".into()
        }
        _ => return None,
    })
}

/// Whether `e` is a lack of resources (disk full, out of memory): the work
/// itself was fine and can be retried as it is. An SQLite IO error on the
/// catalog at `path` counts when its disk is (nearly) full: SQLite reports a
/// shared-memory or WAL file that cannot grow as an IO error.
pub fn is_resource_error(e: &anyhow::Error, path: &Path) -> bool {
    e.chain().any(|c| {
        if let Some(s) = c.downcast_ref::<rusqlite::Error>() {
            return match s.sqlite_error_code() {
                Some(rusqlite::ErrorCode::DiskFull) | Some(rusqlite::ErrorCode::OutOfMemory) => {
                    true
                }
                Some(rusqlite::ErrorCode::SystemIoFailure) => disk_nearly_full(path),
                _ => false,
            };
        }
        if let Some(io) = c.downcast_ref::<std::io::Error>() {
            return matches!(
                io.kind(),
                std::io::ErrorKind::StorageFull | std::io::ErrorKind::OutOfMemory
            );
        }
        false
    })
}

fn configure(conn: &Connection) -> Result<()> {
    conn.busy_timeout(BUSY_TIMEOUT)?;
    // WAL lets readers go on while one writer writes; NORMAL is durable at
    // every checkpoint and safe against application crashes.
    let mode: String = conn.query_row("PRAGMA journal_mode = WAL", [], |r| r.get(0))?;
    if !mode.eq_ignore_ascii_case("wal") {
        bail!("the catalog's file system does not support WAL journaling (got {mode})");
    }
    conn.execute_batch("PRAGMA synchronous = NORMAL; PRAGMA foreign_keys = ON;")?;
    Ok(())
}

/// Apply migrations up to `target`. Public for tests that build an old catalog.
pub fn migrate(conn: &Connection, target: u32) -> Result<()> {
    let mut version: u32 = conn.query_row("PRAGMA user_version", [], |r| r.get(0))?;
    if version > schema::CURRENT {
        bail!(
            "the catalog has schema version {version}, newer than this facereel ({}); upgrade facereel",
            schema::CURRENT
        );
    }
    while version < target {
        let step = schema::MIGRATIONS[version as usize];
        let tx = rusqlite::Transaction::new_unchecked(conn, TransactionBehavior::Immediate)?;
        // Another process may have migrated while we waited for the lock.
        let now: u32 = tx.query_row("PRAGMA user_version", [], |r| r.get(0))?;
        if now == version {
            tx.execute_batch(step)
                .with_context(|| format!("migration to schema version {}", version + 1))?;
            tx.execute_batch(&format!("PRAGMA user_version = {}", version + 1))?;
        }
        tx.commit()?;
        version = conn.query_row("PRAGMA user_version", [], |r| r.get(0))?;
    }
    Ok(())
}

/// Open a bare connection at an older schema version (for migration tests).
pub fn create_at_version(path: &Path, version: u32) -> Result<Connection> {
    let conn = Connection::open(path)?;
    configure(&conn)?;
    migrate(&conn, version)?;
    Ok(conn)
}

pub(crate) fn audit(
    tx: &rusqlite::Transaction<'_>,
    who: &str,
    clip: Option<i64>,
    field: &str,
    old: Option<&str>,
    new: Option<&str>,
) -> Result<()> {
    tx.execute(
        "INSERT INTO audit(who, clip_id, field, old, new) VALUES (?1, ?2, ?3, ?4, ?5)",
        params![who, clip, field, old, new],
    )?;
    Ok(())
}

/// Who is making a change, for the audit table: `$USER` (or `$LOGNAME`),
/// with the OS account of the process beside it when the two differ, and the
/// OS account alone when neither variable is set. The TUI records its edits
/// with the same name.
pub fn current_user() -> String {
    let env = std::env::var("USER")
        .or_else(|_| std::env::var("LOGNAME"))
        .ok()
        .filter(|u| !u.is_empty());
    who(env.as_deref(), os_account().as_deref())
}

fn who(env: Option<&str>, os: Option<&str>) -> String {
    match (env, os) {
        (Some(e), Some(o)) if e != o => format!("{e} (os: {o})"),
        (Some(e), _) => e.to_string(),
        (None, Some(o)) => o.to_string(),
        (None, None) => "unknown".to_string(),
    }
}

/// The name of the process's real user in the password database, else `uid N`.
pub fn os_account() -> Option<String> {
    // SAFETY: getuid has no preconditions; getpwuid_r writes only into the
    // buffers given, and `pw_name` points into `buf`, read before it is dropped.
    unsafe {
        let uid = libc::getuid();
        let mut pwd: libc::passwd = std::mem::zeroed();
        let mut buf = vec![0 as libc::c_char; 4096];
        let mut out: *mut libc::passwd = std::ptr::null_mut();
        let rc = libc::getpwuid_r(uid, &mut pwd, buf.as_mut_ptr(), buf.len(), &mut out);
        if rc == 0 && !out.is_null() && !pwd.pw_name.is_null() {
            let name = std::ffi::CStr::from_ptr(pwd.pw_name)
                .to_string_lossy()
                .to_string();
            if !name.is_empty() {
                return Some(name);
            }
        }
        Some(format!("uid {uid}"))
    }
}

#[cfg(test)]
mod tests {
    use super::who;

    #[test]
    fn who_names_the_os_account_beside_a_different_user_variable() {
        assert_eq!(who(Some("ana"), Some("ana")), "ana");
        assert_eq!(who(Some("ana"), Some("root")), "ana (os: root)");
        assert_eq!(who(None, Some("root")), "root");
        assert_eq!(who(None, None), "unknown");
    }
}

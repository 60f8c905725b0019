//! Versioned schema migrations. `PRAGMA user_version` holds the version a
//! catalog is at; opening a catalog applies the missing steps in order, each in
//! its own transaction. Append new steps; never edit a released one.

/// The steps, in order: step i takes a catalog from version i to i + 1.
pub(crate) const MIGRATIONS: &[&str] = &[
    // 1: people, files, clips, frames.
    r#"
    CREATE TABLE meta (
        key   TEXT PRIMARY KEY,
        value TEXT NOT NULL
    );
    CREATE TABLE actors (
        id         INTEGER PRIMARY KEY,
        name       TEXT NOT NULL UNIQUE,
        notes      TEXT NOT NULL DEFAULT '',
        created_at TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
    );
    CREATE TABLE sessions (
        id         INTEGER PRIMARY KEY,
        name       TEXT NOT NULL UNIQUE,
        date       TEXT NOT NULL DEFAULT '',
        notes      TEXT NOT NULL DEFAULT '',
        created_at TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
    );
    CREATE TABLE media_files (
        id         INTEGER PRIMARY KEY,
        sha256     TEXT NOT NULL UNIQUE,
        path       TEXT NOT NULL,
        size       INTEGER NOT NULL,
        probe      TEXT NOT NULL,
        created_at TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
    );
    CREATE TABLE clips (
        id         INTEGER PRIMARY KEY,
        file_id    INTEGER NOT NULL REFERENCES media_files(id),
        actor_id   INTEGER NOT NULL REFERENCES actors(id),
        session_id INTEGER NOT NULL REFERENCES sessions(id),
        label      TEXT NOT NULL,
        side       TEXT,
        take       TEXT NOT NULL DEFAULT '',
        seg_from   REAL NOT NULL DEFAULT 0,
        seg_to     REAL,
        status     TEXT NOT NULL DEFAULT 'pending' CHECK (status IN ('pending', 'decoded', 'failed')),
        error      TEXT,
        frame_count INTEGER NOT NULL DEFAULT 0,
        created_at TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
        UNIQUE (file_id, seg_from, seg_to)
    );
    CREATE TABLE frames (
        clip_id  INTEGER NOT NULL REFERENCES clips(id) ON DELETE CASCADE,
        idx      INTEGER NOT NULL,
        src_pts  INTEGER NOT NULL,
        src_time REAL NOT NULL,
        label    TEXT NOT NULL,
        side     TEXT,
        PRIMARY KEY (clip_id, idx)
    ) WITHOUT ROWID;
    "#,
    // 2: trims, excluded ranges and the audit trail.
    r#"
    ALTER TABLE clips ADD COLUMN trim_in INTEGER;
    ALTER TABLE clips ADD COLUMN trim_out INTEGER;
    ALTER TABLE sessions ADD COLUMN min_takes INTEGER;
    ALTER TABLE frames ADD COLUMN in_trim INTEGER NOT NULL DEFAULT 1;
    ALTER TABLE frames ADD COLUMN excluded INTEGER NOT NULL DEFAULT 0;
    CREATE TABLE exclusions (
        id       INTEGER PRIMARY KEY,
        clip_id  INTEGER NOT NULL REFERENCES clips(id) ON DELETE CASCADE,
        from_idx INTEGER NOT NULL,
        to_idx   INTEGER NOT NULL,
        reason   TEXT NOT NULL,
        CHECK (from_idx <= to_idx)
    );
    CREATE TABLE audit (
        id      INTEGER PRIMARY KEY,
        at      TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
        who     TEXT NOT NULL,
        clip_id INTEGER,
        field   TEXT NOT NULL,
        old     TEXT,
        new     TEXT
    );
    CREATE INDEX clips_by_actor ON clips(actor_id, label);
    CREATE INDEX audit_by_clip ON audit(clip_id);
    "#,
    // 3: the face stage's per-frame results.
    r#"
    CREATE TABLE faces (
        clip_id    INTEGER NOT NULL,
        idx        INTEGER NOT NULL,
        found      INTEGER NOT NULL,
        score      REAL,
        open_right REAL,
        open_left  REAL,
        yaw        REAL,
        pitch      REAL,
        roll       REAL,
        flags      INTEGER NOT NULL DEFAULT 0,
        record     TEXT,
        PRIMARY KEY (clip_id, idx),
        FOREIGN KEY (clip_id, idx) REFERENCES frames(clip_id, idx) ON DELETE CASCADE
    ) WITHOUT ROWID;
    ALTER TABLE clips ADD COLUMN face_models TEXT;
    "#,
    // 4: classifier evaluations and their per-frame predictions.
    r#"
    CREATE TABLE eval_runs (
        id             INTEGER PRIMARY KEY,
        at             TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
        model_sha256   TEXT NOT NULL,
        model_path     TEXT NOT NULL,
        kind           TEXT NOT NULL,
        dataset        TEXT NOT NULL,
        dataset_source TEXT NOT NULL,
        split          TEXT NOT NULL,
        threshold      REAL NOT NULL,
        frames         INTEGER NOT NULL,
        metrics        TEXT NOT NULL
    );
    CREATE INDEX eval_runs_by_model ON eval_runs(model_sha256, id);
    CREATE TABLE eval_predictions (
        run_id     INTEGER NOT NULL REFERENCES eval_runs(id) ON DELETE CASCADE,
        clip_id    INTEGER NOT NULL,
        frame      INTEGER NOT NULL,
        actor      TEXT NOT NULL,
        label      TEXT NOT NULL,
        output     TEXT NOT NULL,
        target     REAL,
        prediction REAL NOT NULL,
        PRIMARY KEY (run_id, clip_id, frame, output)
    ) WITHOUT ROWID;
    "#,
    // 5: the catalog's own application id; each file's modification time, so
    // that a file whose size and time are unchanged is not hashed again; and
    // which decode has claimed a pending clip.
    r#"
    PRAGMA application_id = 1179796812;
    ALTER TABLE media_files ADD COLUMN mtime_ns INTEGER;
    ALTER TABLE clips ADD COLUMN claimed_by TEXT;
    "#,
    // 6: each actor's neutral face, set by hand or fixed from an estimate,
    // with where it came from. `points` is JSON, 68 [x, y] in the template's
    // frame (the face stage's alignment of the record's landmarks).
    r#"
    CREATE TABLE actor_neutrals (
        actor_id INTEGER PRIMARY KEY REFERENCES actors(id) ON DELETE CASCADE,
        points   TEXT NOT NULL,
        method   TEXT NOT NULL CHECK (method IN ('frame', 'take', 'estimate')),
        clip_id  INTEGER,
        frame    INTEGER,
        faces    INTEGER NOT NULL,
        source   TEXT NOT NULL,
        set_by   TEXT NOT NULL,
        set_at   TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
    );
    "#,
    // 7: the per-clip counts the clip list, `status` and the TUI read (usable
    // frames, frames with a face record, faces found), kept on the clip by
    // every write that changes them (`clips::refresh_counts`), so that listing
    // a million-frame catalog reads 2,000 rows and not the face records (99%
    // of its bytes); the indexes let one clip's counts be taken again cheaply.
    r#"
    CREATE INDEX faces_found ON faces(clip_id, found);
    CREATE INDEX frames_usable ON frames(clip_id, in_trim, excluded);
    ALTER TABLE clips ADD COLUMN usable_frames INTEGER NOT NULL DEFAULT 0;
    ALTER TABLE clips ADD COLUMN face_frames INTEGER NOT NULL DEFAULT 0;
    ALTER TABLE clips ADD COLUMN faces_found INTEGER NOT NULL DEFAULT 0;
    UPDATE clips SET
        usable_frames = (SELECT count(*) FROM frames f
                         WHERE f.clip_id = clips.id AND f.in_trim = 1 AND f.excluded = 0),
        face_frames = (SELECT count(*) FROM faces fa WHERE fa.clip_id = clips.id),
        faces_found = (SELECT count(*) FROM faces fa WHERE fa.clip_id = clips.id AND fa.found = 1);
    "#,
];

/// The version a catalog is at after every step.
pub const CURRENT: u32 = MIGRATIONS.len() as u32;

//! The results store: every trial in one SQLite table.

use std::path::Path;

use blindswitch_schemas::control::{Outcome, ResultsFilter, TrialRecord};
use rusqlite::{params, Connection, OptionalExtension};

/// The store could not be used.
#[derive(Debug, thiserror::Error)]
#[error("results database {path}: {reason}")]
pub struct StoreError {
    /// The file.
    pub path: String,
    /// What went wrong.
    pub reason: String,
}

/// An open results database.
pub struct Store {
    // A mutex makes the store shareable across the supervisor's tasks; SQLite calls are short.
    conn: std::sync::Mutex<Connection>,
    path: String,
}

impl std::fmt::Debug for Store {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Store").field("path", &self.path).finish()
    }
}

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS trials (
    trial_id    TEXT PRIMARY KEY,
    trial_key   TEXT NOT NULL,
    protocol    TEXT NOT NULL,
    model_id    TEXT NOT NULL,
    model_name  TEXT NOT NULL,
    variant     TEXT NOT NULL,
    object      TEXT NOT NULL,
    object_set  TEXT NOT NULL,
    position_m  REAL NOT NULL,
    repetition  INTEGER NOT NULL,
    seed        INTEGER NOT NULL,
    outcome     TEXT NOT NULL,
    opened_s    REAL,
    rest_s      REAL,
    duration_s  REAL NOT NULL,
    reason      TEXT NOT NULL,
    recording   TEXT NOT NULL,
    software    TEXT NOT NULL,
    finished_at TEXT NOT NULL,
    samples     INTEGER NOT NULL DEFAULT 0,
    samples_lost INTEGER NOT NULL DEFAULT 0,
    recording_error TEXT NOT NULL DEFAULT '',
    digest      TEXT NOT NULL DEFAULT '',
    deadline_misses INTEGER NOT NULL DEFAULT 0
);
CREATE INDEX IF NOT EXISTS trials_by_key ON trials (protocol, model_id, trial_key);
-- One result per trial slot: an aborted trial is run again on resume (its row stays, as the
-- record of what went wrong), a finished one never is, so a second finished row for a slot
-- means two supervisors ran one protocol at once.
CREATE UNIQUE INDEX IF NOT EXISTS one_result_per_slot ON trials (protocol, model_id, trial_key)
    WHERE outcome != 'aborted';
-- Trials under way: written when a trial starts (its record as JSON, already marked aborted),
-- removed in the transaction that stores its result. A row left here means the supervisor
-- stopped in the middle of that trial; its next start stores it (`Store::recover_interrupted`).
-- Keyed by rig: supervisors of several rigs (`eval --lanes`) may share one database, and each
-- recovers only its own rig's trials.
CREATE TABLE IF NOT EXISTS running (
    trial_id  TEXT PRIMARY KEY,
    rig       TEXT NOT NULL,
    trial_key TEXT NOT NULL,
    record    TEXT NOT NULL
);
";

/// The columns of a stored trial in table order: `trial_key` (the store's own, for resuming)
/// and then the fields of a `TrialRecord`, under their names. `insert` binds them in this
/// order and `query` reads them back by name.
const COLUMNS: [&str; 24] = [
    "trial_id",
    "trial_key",
    "protocol",
    "model_id",
    "model_name",
    "variant",
    "object",
    "object_set",
    "position_m",
    "repetition",
    "seed",
    "outcome",
    "opened_s",
    "rest_s",
    "duration_s",
    "reason",
    "recording",
    "software",
    "finished_at",
    "samples",
    "samples_lost",
    "recording_error",
    "digest",
    "deadline_misses",
];

/// Columns added after the first release, with their definitions: a database made before
/// them gets them (with the default) when it is opened.
const ADDED: [(&str, &str); 5] = [
    ("samples", "INTEGER NOT NULL DEFAULT 0"),
    ("samples_lost", "INTEGER NOT NULL DEFAULT 0"),
    ("recording_error", "TEXT NOT NULL DEFAULT ''"),
    ("digest", "TEXT NOT NULL DEFAULT ''"),
    ("deadline_misses", "INTEGER NOT NULL DEFAULT 0"),
];

impl Store {
    /// Opens (or creates) the database.
    pub fn open(path: &Path) -> Result<Self, StoreError> {
        let name = path.display().to_string();
        let err = |e: &dyn std::fmt::Display| StoreError { path: name.clone(), reason: e.to_string() };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| err(&e))?;
        }
        let conn = Connection::open(path).map_err(|e| err(&e))?;
        Self::with(conn, name)
    }

    /// Opens a database that exists, never creating one: what a reader (the dashboard, a
    /// comparison) uses, so a mistyped path is an error rather than an empty new file.
    pub fn open_existing(path: &Path) -> Result<Self, StoreError> {
        let name = path.display().to_string();
        if !path.is_file() {
            return Err(StoreError {
                path: name,
                reason: "no such database file (a reader never creates one)".into(),
            });
        }
        let flags = rusqlite::OpenFlags::SQLITE_OPEN_READ_WRITE | rusqlite::OpenFlags::SQLITE_OPEN_NO_MUTEX;
        let conn = Connection::open_with_flags(path, flags)
            .map_err(|e| StoreError { path: name.clone(), reason: e.to_string() })?;
        Self::with(conn, name)
    }

    /// The schema, and the columns added since, on an open connection.
    fn with(conn: Connection, name: String) -> Result<Self, StoreError> {
        let err = |e: &dyn std::fmt::Display| StoreError { path: name.clone(), reason: e.to_string() };
        conn.execute_batch(SCHEMA).map_err(|e| err(&e))?;
        let have: Vec<String> = conn
            .prepare("SELECT name FROM pragma_table_info('trials')")
            .and_then(|mut st| st.query_map([], |r| r.get(0))?.collect())
            .map_err(|e| err(&e))?;
        for (column, definition) in ADDED {
            if !have.iter().any(|c| c == column) {
                conn.execute_batch(&format!("ALTER TABLE trials ADD COLUMN {column} {definition}"))
                    .map_err(|e| err(&e))?;
            }
        }
        Ok(Self { conn: std::sync::Mutex::new(conn), path: name })
    }

    fn conn(&self) -> std::sync::MutexGuard<'_, Connection> {
        self.conn.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn err(&self, e: rusqlite::Error) -> StoreError {
        StoreError { path: self.path.clone(), reason: e.to_string() }
    }

    /// Stores a trial (and forgets that it was under way, in the same transaction).
    pub fn insert(&self, trial_key: &str, r: &TrialRecord) -> Result<(), StoreError> {
        let mut conn = self.conn();
        let tx = conn.transaction().map_err(|e| self.err(e))?;
        insert_into(&tx, trial_key, r).map_err(|e| self.err(e))?;
        tx.commit().map_err(|e| self.err(e))
    }

    /// How many trials are stored (of `protocol`, if given), aborted ones included.
    pub fn count(&self, protocol: Option<&str>) -> Result<usize, StoreError> {
        self.conn()
            .query_row(
                "SELECT COUNT(*) FROM trials WHERE ?1 IS NULL OR protocol = ?1",
                params![protocol],
                |r| r.get::<_, i64>(0),
            )
            .map(|n| usize::try_from(n).unwrap_or(0))
            .map_err(|e| self.err(e))
    }

    /// SQLite's own check of the file: `ok`, or what is wrong.
    pub fn integrity_check(&self) -> Result<String, StoreError> {
        self.conn().query_row("PRAGMA integrity_check", [], |r| r.get(0)).map_err(|e| self.err(e))
    }

    /// Notes that a trial has started: `r` is what is stored for it if the supervisor stops
    /// before [`Store::insert`] stores its result (an aborted record saying why).
    pub fn begin(&self, rig: &str, trial_key: &str, r: &TrialRecord) -> Result<(), StoreError> {
        let json = serde_json::to_string(r)
            .map_err(|e| StoreError { path: self.path.clone(), reason: e.to_string() })?;
        self.conn()
            .execute(
                "INSERT OR REPLACE INTO running (trial_id, rig, trial_key, record) VALUES (?1, ?2, ?3, ?4)",
                params![r.trial_id, rig, trial_key, json],
            )
            .map(|_| ())
            .map_err(|e| self.err(e))
    }

    /// Stores the trials of `rig` that were under way when its supervisor last stopped (each
    /// as the record [`Store::begin`] was given, `finished_at` set to `now`) and returns them.
    /// Only the rig's supervisor may call it, at its start: anyone else could take a trial
    /// that is running for one that was cut short.
    pub fn recover_interrupted(&self, rig: &str, now: &str) -> Result<Vec<TrialRecord>, StoreError> {
        let mut conn = self.conn();
        let tx = conn.transaction().map_err(|e| self.err(e))?;
        let rows: Vec<(String, String)> = tx
            .prepare("SELECT trial_key, record FROM running WHERE rig = ?1 ORDER BY rowid")
            .and_then(|mut st| st.query_map(params![rig], |r| Ok((r.get(0)?, r.get(1)?)))?.collect())
            .map_err(|e| self.err(e))?;
        let mut recovered = Vec::new();
        for (key, json) in rows {
            // A record this build cannot read is left where it is, for a person to look at.
            let Ok(mut r) = serde_json::from_str::<TrialRecord>(&json) else {
                tracing::warn!(trial_key = %key, "an interrupted trial's record is unreadable; left in table `running`");
                continue;
            };
            r.finished_at = now.to_owned();
            insert_into(&tx, &key, &r).map_err(|e| self.err(e))?;
            recovered.push(r);
        }
        tx.commit().map_err(|e| self.err(e))?;
        Ok(recovered)
    }

    /// Whether a trial of this protocol, model and key has an outcome (aborted ones do not
    /// count: resuming runs them again).
    pub fn has_outcome(&self, protocol: &str, model_id: &str, trial_key: &str) -> Result<bool, StoreError> {
        self.conn()
            .query_row(
                "SELECT 1 FROM trials WHERE protocol = ?1 AND model_id = ?2 AND trial_key = ?3 AND outcome != 'aborted' LIMIT 1",
                params![protocol, model_id, trial_key],
                |_| Ok(()),
            )
            .optional()
            .map(|o| o.is_some())
            .map_err(|e| self.err(e))
    }

    /// Stored trials matching the filter, oldest first.
    pub fn query(&self, f: &ResultsFilter) -> Result<Vec<TrialRecord>, StoreError> {
        let conn = self.conn();
        let mut stmt = conn
            .prepare(&format!(
                "SELECT {} FROM trials
                     WHERE (?1 IS NULL OR model_name = ?1 OR model_id = ?1)
                       AND (?2 IS NULL OR variant = ?2)
                       AND (?3 IS NULL OR object_set = ?3)
                       AND (?4 IS NULL OR outcome = ?4)
                     ORDER BY rowid",
                COLUMNS.join(", ")
            ))
            .map_err(|e| self.err(e))?;
        let rows = stmt
            .query_map(params![f.model, f.variant, f.set, f.outcome.map(Outcome::name)], |r| {
                let outcome: String = r.get("outcome")?;
                Ok(TrialRecord {
                    trial_id: r.get("trial_id")?,
                    protocol: r.get("protocol")?,
                    model_id: r.get("model_id")?,
                    model_name: r.get("model_name")?,
                    variant: r.get("variant")?,
                    object: r.get("object")?,
                    object_set: r.get("object_set")?,
                    position_m: r.get("position_m")?,
                    repetition: r.get("repetition")?,
                    seed: r.get::<_, i64>("seed")? as u64,
                    outcome: outcome.parse().map_err(|e: blindswitch_schemas::control::UnknownOutcome| {
                        rusqlite::Error::FromSqlConversionFailure(
                            11,
                            rusqlite::types::Type::Text,
                            Box::new(e),
                        )
                    })?,
                    opened_s: r.get("opened_s")?,
                    rest_s: r.get("rest_s")?,
                    duration_s: r.get("duration_s")?,
                    reason: r.get("reason")?,
                    recording: r.get("recording")?,
                    software: r.get("software")?,
                    finished_at: r.get("finished_at")?,
                    samples: r.get::<_, i64>("samples")? as u64,
                    samples_lost: r.get::<_, i64>("samples_lost")? as u64,
                    recording_error: r.get("recording_error")?,
                    digest: r.get("digest")?,
                    deadline_misses: r.get("deadline_misses")?,
                })
            })
            .map_err(|e| self.err(e))?;
        rows.collect::<Result<Vec<_>, _>>().map_err(|e| self.err(e))
    }
}

/// One trial row, inside the caller's transaction, and the trial no longer under way.
fn insert_into(conn: &Connection, trial_key: &str, r: &TrialRecord) -> rusqlite::Result<()> {
    conn.execute("DELETE FROM running WHERE trial_id = ?1", params![r.trial_id])?;
    conn.execute(
        &format!(
            "INSERT INTO trials ({}) VALUES ({})",
            COLUMNS.join(", "),
            (1..=COLUMNS.len()).map(|i| format!("?{i}")).collect::<Vec<_>>().join(", ")
        ),
        params![
            r.trial_id,
            trial_key,
            r.protocol,
            r.model_id,
            r.model_name,
            r.variant,
            r.object,
            r.object_set,
            r.position_m,
            r.repetition,
            r.seed as i64,
            r.outcome.name(),
            r.opened_s,
            r.rest_s,
            r.duration_s,
            r.reason,
            r.recording,
            r.software,
            r.finished_at,
            r.samples as i64,
            r.samples_lost as i64,
            r.recording_error,
            r.digest,
            r.deadline_misses
        ],
    )
    .map(|_| ())
}

/// Trials stored so far in the results database at `db` (of `protocol`, if given), for
/// progress bars that watch a database other processes write: 0 while it is not there yet or
/// busy.
pub fn stored_count(db: &Path, protocol: Option<&str>) -> usize {
    if !db.is_file() {
        return 0;
    }
    Store::open(db).and_then(|s| s.count(protocol)).unwrap_or(0)
}

//! # hairbrush-storage
//!
//! Sessions, their change log (automerge change bytes, in arrival order), snapshots that bound load
//! time, users, and hashed access tokens with roles. SQLite in WAL mode with `synchronous = FULL`:
//! [`Store::append_changes`] returns only after its transaction is on disk, so a change reported
//! stored survives a crash (kill -9, and power loss as far as the disk honours fsync). Migrations are
//! SQL strings in the binary, applied in order and recorded in `hairbrush_migrations`; queries use
//! sqlx's runtime API, so building needs no database. The same methods are what a PostgreSQL store
//! will implement for a relay fleet.
//!
//! Storage knows nothing of ops: it keeps opaque change bytes and counts.

#![forbid(unsafe_code)]

use sha2::{Digest, Sha256};
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};
use sqlx::{Row, Sqlite, Transaction};
use std::path::Path;
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use thiserror::Error;

/// What can go wrong in storage.
#[derive(Debug, Error)]
pub enum StorageError {
    /// The database could not be opened, read or written.
    #[error("database {path}: {message}")]
    Db {
        /// The database file.
        path: String,
        /// What failed.
        message: String,
    },
    /// A session, token or snapshot that does not exist.
    #[error("unknown {what}: {id}")]
    NotFound {
        /// What was looked up.
        what: &'static str,
        /// Its key.
        id: String,
    },
    /// An argument that cannot be stored.
    #[error("invalid {what}: {why}")]
    Invalid {
        /// What.
        what: &'static str,
        /// Why.
        why: String,
    },
}

/// Result type of this crate.
pub type Result<T, E = StorageError> = std::result::Result<T, E>;

/// A role in a session.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Role {
    /// Full control, can issue tokens.
    Owner,
    /// Can edit.
    Editor,
    /// Receives everything, changes nothing (a supervisor).
    Viewer,
}

impl Role {
    /// Its name in the database and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Owner => "owner",
            Role::Editor => "editor",
            Role::Viewer => "viewer",
        }
    }

    /// Parses `owner`, `editor` or `viewer`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "owner" => Ok(Role::Owner),
            "editor" => Ok(Role::Editor),
            "viewer" => Ok(Role::Viewer),
            other => Err(StorageError::Invalid {
                what: "role",
                why: format!("{other:?} is not owner, editor or viewer"),
            }),
        }
    }

    /// Whether this role may change the session.
    pub fn can_write(self) -> bool {
        self != Role::Viewer
    }
}

/// A session's row.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SessionInfo {
    /// Its id (32 hex digits).
    pub id: String,
    /// Its name.
    pub name: String,
    /// Creation time, ms since the Unix epoch.
    pub created_ms: i64,
    /// Changes stored.
    pub n_changes: i64,
    /// Ops in those changes.
    pub n_ops: i64,
}

/// One stored change.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StoredChange {
    /// Its position in the session's log (from 1).
    pub seq: i64,
    /// Ops it holds.
    pub n_ops: i64,
    /// The automerge change bytes.
    pub bytes: Vec<u8>,
}

/// A snapshot: the saved document after the changes up to `upto_seq`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Snapshot {
    /// Last change it includes.
    pub upto_seq: i64,
    /// Ops in the document.
    pub n_ops: i64,
    /// The saved automerge document.
    pub bytes: Vec<u8>,
}

/// Who a token belongs to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Grant {
    /// The session.
    pub session: String,
    /// The user.
    pub user: String,
    /// Their role.
    pub role: Role,
}

/// Largest change accepted, in bytes.
pub const MAX_CHANGE_BYTES: usize = 64 << 20;

const MIGRATIONS: &[&str] = &[
    // 1: sessions, change log, snapshots, users, tokens.
    "CREATE TABLE sessions (
        id TEXT PRIMARY KEY,
        name TEXT NOT NULL,
        created_ms INTEGER NOT NULL
    );
    CREATE TABLE changes (
        session_id TEXT NOT NULL REFERENCES sessions(id),
        seq INTEGER NOT NULL,
        n_ops INTEGER NOT NULL,
        bytes BLOB NOT NULL,
        stored_ms INTEGER NOT NULL,
        PRIMARY KEY (session_id, seq)
    ) WITHOUT ROWID;
    CREATE TABLE snapshots (
        session_id TEXT NOT NULL REFERENCES sessions(id),
        upto_seq INTEGER NOT NULL,
        n_ops INTEGER NOT NULL,
        bytes BLOB NOT NULL,
        PRIMARY KEY (session_id, upto_seq)
    ) WITHOUT ROWID;
    CREATE TABLE users (
        name TEXT PRIMARY KEY,
        created_ms INTEGER NOT NULL
    );
    CREATE TABLE tokens (
        hash TEXT PRIMARY KEY,
        session_id TEXT NOT NULL REFERENCES sessions(id),
        user_name TEXT NOT NULL REFERENCES users(name),
        role TEXT NOT NULL CHECK (role IN ('owner', 'editor', 'viewer')),
        created_ms INTEGER NOT NULL,
        revoked_ms INTEGER
    );
    CREATE INDEX tokens_by_user ON tokens (session_id, user_name);",
];

fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as i64)
}

/// One session's part of a batch append: the session id and its `(change bytes, n_ops)`.
pub type BatchEntry<'a> = (&'a str, &'a [(&'a [u8], i64)]);

/// One row of a batch append: its entry in the batch, session, n_ops and change bytes.
type BatchRow<'a> = (usize, &'a str, i64, &'a [u8]);

/// SHA-256 (hex) of a token: what the database keeps.
pub fn hash_token(token: &str) -> String {
    Sha256::digest(token.as_bytes())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The store.
#[derive(Debug, Clone)]
pub struct Store {
    pool: SqlitePool,
    path: String,
}

impl Store {
    /// Opens (creating it if missing) the database at `path`, checks its integrity and applies
    /// pending migrations.
    pub async fn open(path: &Path) -> Result<Self> {
        let shown = path.display().to_string();
        let options = SqliteConnectOptions::new()
            .filename(path)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Full)
            .foreign_keys(true)
            .busy_timeout(Duration::from_secs(10));
        let pool = SqlitePoolOptions::new()
            // sqlx pings a connection before lending it by default. For SQLite that is one more round
            // trip to the connection's own thread per statement — per group commit of the relay —
            // for a connection in this process that cannot have gone away; on a busy machine each
            // round trip waits for the scheduler. Without it, under the relay's 50-session load test
            // (five interleaved pairs): commit p50 1.0–2.6 ms against 1.5–4.2 ms, visible p99 lower
            // in four of five runs.
            .test_before_acquire(false)
            .max_connections(4)
            .connect_with(options)
            .await
            .map_err(|e| StorageError::Db {
                path: shown.clone(),
                message: format!("cannot open: {e}"),
            })?;
        let store = Self { pool, path: shown };
        store.check_integrity().await?;
        store.migrate().await?;
        Ok(store)
    }

    fn db_error(&self, doing: &str) -> impl Fn(sqlx::Error) -> StorageError + '_ {
        let doing = doing.to_string();
        move |e| StorageError::Db {
            path: self.path.clone(),
            message: format!("{doing}: {e}"),
        }
    }

    async fn check_integrity(&self) -> Result<()> {
        let rows = sqlx::query("PRAGMA quick_check")
            .fetch_all(&self.pool)
            .await
            .map_err(self.db_error("integrity check failed (corrupt or truncated database?)"))?;
        let verdict: Vec<String> = rows
            .iter()
            .filter_map(|r| r.try_get::<String, _>(0).ok())
            .collect();
        if verdict != ["ok"] {
            return Err(StorageError::Db {
                path: self.path.clone(),
                message: format!("integrity check failed: {}", verdict.join("; ")),
            });
        }
        Ok(())
    }

    async fn migrate(&self) -> Result<()> {
        let err = self.db_error("migration");
        sqlx::query(
            "CREATE TABLE IF NOT EXISTS hairbrush_migrations (
                version INTEGER PRIMARY KEY, applied_ms INTEGER NOT NULL)",
        )
        .execute(&self.pool)
        .await
        .map_err(&err)?;
        let applied: i64 =
            sqlx::query("SELECT COALESCE(MAX(version), 0) FROM hairbrush_migrations")
                .fetch_one(&self.pool)
                .await
                .and_then(|r| r.try_get(0))
                .map_err(&err)?;
        if applied > MIGRATIONS.len() as i64 {
            return Err(StorageError::Db {
                path: self.path.clone(),
                message: format!(
                    "written by a newer HairBrush (schema {applied}, this build knows {})",
                    MIGRATIONS.len()
                ),
            });
        }
        for (k, sql) in MIGRATIONS.iter().enumerate().skip(applied as usize) {
            let mut tx = self.pool.begin().await.map_err(&err)?;
            sqlx::raw_sql(*sql).execute(&mut *tx).await.map_err(&err)?;
            sqlx::query("INSERT INTO hairbrush_migrations (version, applied_ms) VALUES (?, ?)")
                .bind(k as i64 + 1)
                .bind(now_ms())
                .execute(&mut *tx)
                .await
                .map_err(&err)?;
            tx.commit().await.map_err(&err)?;
        }
        Ok(())
    }

    /// The schema version (number of migrations applied).
    pub async fn schema_version(&self) -> Result<i64> {
        sqlx::query("SELECT COALESCE(MAX(version), 0) FROM hairbrush_migrations")
            .fetch_one(&self.pool)
            .await
            .and_then(|r| r.try_get(0))
            .map_err(self.db_error("schema version"))
    }

    /// Creates a session with a random id.
    pub async fn create_session(&self, name: &str) -> Result<SessionInfo> {
        if name.is_empty() || name.len() > 256 {
            return Err(StorageError::Invalid {
                what: "session name",
                why: "needs 1 to 256 bytes".into(),
            });
        }
        let created_ms = now_ms();
        let row = sqlx::query(
            "INSERT INTO sessions (id, name, created_ms) VALUES (lower(hex(randomblob(16))), ?, ?)
             RETURNING id",
        )
        .bind(name)
        .bind(created_ms)
        .fetch_one(&self.pool)
        .await
        .map_err(self.db_error("create session"))?;
        Ok(SessionInfo {
            id: row.try_get(0).map_err(self.db_error("create session"))?,
            name: name.to_string(),
            created_ms,
            n_changes: 0,
            n_ops: 0,
        })
    }

    /// Creates a session with a given id (importing a document); an error when it exists.
    pub async fn create_session_with_id(&self, id: &str, name: &str) -> Result<SessionInfo> {
        if id.is_empty()
            || id.len() > 128
            || !id.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-')
        {
            return Err(StorageError::Invalid {
                what: "session id",
                why: format!("{id:?} is not 1 to 128 letters, digits or dashes"),
            });
        }
        if self.session(id).await.is_ok() {
            return Err(StorageError::Invalid {
                what: "session id",
                why: format!("session {id} already exists in this database"),
            });
        }
        let created_ms = now_ms();
        sqlx::query("INSERT INTO sessions (id, name, created_ms) VALUES (?, ?, ?)")
            .bind(id)
            .bind(name)
            .bind(created_ms)
            .execute(&self.pool)
            .await
            .map_err(self.db_error("create session"))?;
        Ok(SessionInfo {
            id: id.to_string(),
            name: name.to_string(),
            created_ms,
            n_changes: 0,
            n_ops: 0,
        })
    }

    /// A session's row, with its change and op counts.
    pub async fn session(&self, id: &str) -> Result<SessionInfo> {
        let row = sqlx::query(
            "SELECT s.id, s.name, s.created_ms, COUNT(c.seq), COALESCE(SUM(c.n_ops), 0)
             FROM sessions s LEFT JOIN changes c ON c.session_id = s.id
             WHERE s.id = ? GROUP BY s.id",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await
        .map_err(self.db_error("read session"))?
        .ok_or_else(|| StorageError::NotFound {
            what: "session",
            id: id.to_string(),
        })?;
        let err = self.db_error("read session");
        Ok(SessionInfo {
            id: row.try_get(0).map_err(&err)?,
            name: row.try_get(1).map_err(&err)?,
            created_ms: row.try_get(2).map_err(&err)?,
            n_changes: row.try_get(3).map_err(&err)?,
            n_ops: row.try_get(4).map_err(&err)?,
        })
    }

    /// All sessions, oldest first.
    pub async fn sessions(&self) -> Result<Vec<SessionInfo>> {
        let ids: Vec<String> = sqlx::query("SELECT id FROM sessions ORDER BY created_ms, id")
            .fetch_all(&self.pool)
            .await
            .map_err(self.db_error("list sessions"))?
            .iter()
            .filter_map(|r| r.try_get(0).ok())
            .collect();
        let mut out = Vec::with_capacity(ids.len());
        for id in ids {
            out.push(self.session(&id).await?);
        }
        Ok(out)
    }

    /// Appends changes `(bytes, n_ops)` to a session's log in one transaction; returns their
    /// sequence numbers once the transaction is durable.
    pub async fn append_changes(
        &self,
        session: &str,
        changes: &[(&[u8], i64)],
    ) -> Result<Vec<i64>> {
        let mut seqs = self.append_batch(&[(session, changes)]).await?;
        Ok(seqs.pop().unwrap_or_default())
    }

    /// Appends changes to several sessions' logs in one transaction (the relay's group commit);
    /// returns each session's new sequence numbers once the transaction is durable. Nothing is
    /// stored when anything is refused.
    pub async fn append_batch(&self, batch: &[BatchEntry<'_>]) -> Result<Vec<Vec<i64>>> {
        for (_, changes) in batch {
            if let Some((b, _)) = changes.iter().find(|(b, _)| b.len() > MAX_CHANGE_BYTES) {
                return Err(StorageError::Invalid {
                    what: "change",
                    why: format!("{} bytes exceeds {MAX_CHANGE_BYTES}", b.len()),
                });
            }
        }
        let rows: Vec<BatchRow<'_>> = batch
            .iter()
            .enumerate()
            .flat_map(|(e, (session, changes))| {
                changes.iter().map(move |(b, n)| (e, *session, *n, *b))
            })
            .collect();
        let mut out: Vec<Vec<i64>> = batch
            .iter()
            .map(|(_, c)| Vec::with_capacity(c.len()))
            .collect();
        if rows.is_empty() {
            return Ok(out);
        }
        let err = self.db_error("append changes");
        let stored_ms = now_ms();
        // One statement per 512 rows, and a batch of one statement needs no explicit transaction:
        // every statement is a round trip to sqlx's SQLite thread, and on a busy machine each
        // round trip can wait for a scheduler slice. The statement numbers each session's rows
        // after that session's last seq (one descent of the primary key per row; SQLite runs a
        // SELECT that reads the table it inserts into to completion first, so the rows of one
        // statement do not see each other) and returns the seqs it gave.
        const ROWS: usize = 512;
        let chunks: Vec<&[BatchRow<'_>]> = rows.chunks(ROWS).collect();
        let mut tx: Option<Transaction<'_, Sqlite>> = if chunks.len() > 1 {
            Some(self.pool.begin().await.map_err(&err)?)
        } else {
            None
        };
        for chunk in chunks {
            let sql = format!(
                "INSERT INTO changes (session_id, seq, n_ops, bytes, stored_ms) \
                 SELECT v.column1, \
                 COALESCE((SELECT MAX(c.seq) FROM changes c WHERE c.session_id = v.column1), 0) \
                 + v.column2, v.column3, v.column4, v.column5 FROM (VALUES {}) AS v \
                 RETURNING session_id, seq",
                vec!["(?, ?, ?, ?, ?)"; chunk.len()].join(", ")
            );
            // Each row's place among its session's rows of this statement, from 1.
            let mut nth: std::collections::BTreeMap<&str, i64> = std::collections::BTreeMap::new();
            let places: Vec<i64> = chunk
                .iter()
                .map(|(_, session, _, _)| {
                    let k = nth.entry(session).or_insert(0);
                    *k += 1;
                    *k
                })
                .collect();
            // Only placeholders are added to the text; every value is bound.
            let mut q = sqlx::query(sqlx::AssertSqlSafe(sql));
            for ((_, session, n_ops, bytes), k) in chunk.iter().zip(&places) {
                q = q
                    .bind(*session)
                    .bind(*k)
                    .bind(*n_ops)
                    .bind(*bytes)
                    .bind(stored_ms);
            }
            let returned = match tx.as_mut() {
                Some(t) => q.fetch_all(&mut **t).await,
                None => q.fetch_all(&self.pool).await,
            };
            let returned = match returned {
                Ok(r) => r,
                Err(e) => {
                    drop(tx);
                    return Err(self.missing_session(batch).await.unwrap_or_else(|| err(e)));
                }
            };
            if returned.len() != chunk.len() {
                return Err(StorageError::Db {
                    path: self.path.clone(),
                    message: format!(
                        "append changes: {} rows inserted, {} expected",
                        returned.len(),
                        chunk.len()
                    ),
                });
            }
            // The lowest seq each session got is its last seq before this statement, plus 1.
            let mut first: std::collections::BTreeMap<String, i64> =
                std::collections::BTreeMap::new();
            for row in &returned {
                let id: String = row.try_get(0).map_err(&err)?;
                let seq: i64 = row.try_get(1).map_err(&err)?;
                let f = first.entry(id).or_insert(seq);
                *f = (*f).min(seq);
            }
            for ((e, session, _, _), k) in chunk.iter().zip(&places) {
                let base = first.get(*session).copied().unwrap_or(1) - 1;
                out[*e].push(base + k);
            }
        }
        if let Some(t) = tx {
            t.commit().await.map_err(&err)?;
        }
        Ok(out)
    }

    /// The first session of `batch` that does not exist, as the error to report.
    async fn missing_session(&self, batch: &[BatchEntry<'_>]) -> Option<StorageError> {
        for (session, _) in batch {
            if let Err(e @ StorageError::NotFound { .. }) = self.session(session).await {
                return Some(e);
            }
        }
        None
    }

    /// A session's changes after `after_seq`, in order.
    pub async fn changes_after(&self, session: &str, after_seq: i64) -> Result<Vec<StoredChange>> {
        let err = self.db_error("read changes");
        let rows = sqlx::query(
            "SELECT seq, n_ops, bytes FROM changes WHERE session_id = ? AND seq > ? ORDER BY seq",
        )
        .bind(session)
        .bind(after_seq)
        .fetch_all(&self.pool)
        .await
        .map_err(&err)?;
        rows.iter()
            .map(|r| {
                Ok(StoredChange {
                    seq: r.try_get(0).map_err(&err)?,
                    n_ops: r.try_get(1).map_err(&err)?,
                    bytes: r.try_get(2).map_err(&err)?,
                })
            })
            .collect()
    }

    /// Saves a snapshot of the document after change `upto_seq`.
    pub async fn save_snapshot(&self, session: &str, snapshot: &Snapshot) -> Result<()> {
        sqlx::query(
            "INSERT OR REPLACE INTO snapshots (session_id, upto_seq, n_ops, bytes) VALUES (?, ?, ?, ?)",
        )
        .bind(session)
        .bind(snapshot.upto_seq)
        .bind(snapshot.n_ops)
        .bind(&snapshot.bytes)
        .execute(&self.pool)
        .await
        .map_err(self.db_error("save snapshot"))?;
        Ok(())
    }

    /// The latest snapshot of a session.
    pub async fn latest_snapshot(&self, session: &str) -> Result<Option<Snapshot>> {
        let err = self.db_error("read snapshot");
        let row = sqlx::query(
            "SELECT upto_seq, n_ops, bytes FROM snapshots WHERE session_id = ?
             ORDER BY upto_seq DESC LIMIT 1",
        )
        .bind(session)
        .fetch_optional(&self.pool)
        .await
        .map_err(&err)?;
        row.map(|r| {
            Ok(Snapshot {
                upto_seq: r.try_get(0).map_err(&err)?,
                n_ops: r.try_get(1).map_err(&err)?,
                bytes: r.try_get(2).map_err(&err)?,
            })
        })
        .transpose()
    }

    /// Drops the snapshots of a session (for example when one turned out unreadable); the change
    /// log alone still rebuilds it.
    pub async fn drop_snapshots(&self, session: &str) -> Result<()> {
        sqlx::query("DELETE FROM snapshots WHERE session_id = ?")
            .bind(session)
            .execute(&self.pool)
            .await
            .map_err(self.db_error("drop snapshots"))?;
        Ok(())
    }

    /// Issues a random token for `user` in `session` with `role` and returns it; only its hash is
    /// stored.
    pub async fn issue_token(&self, session: &str, user: &str, role: Role) -> Result<String> {
        if user.is_empty() || user.len() > 256 {
            return Err(StorageError::Invalid {
                what: "user name",
                why: "needs 1 to 256 bytes".into(),
            });
        }
        self.session(session).await?;
        let err = self.db_error("issue token");
        let token: String = sqlx::query("SELECT 'hb_' || lower(hex(randomblob(32)))")
            .fetch_one(&self.pool)
            .await
            .and_then(|r| r.try_get(0))
            .map_err(&err)?;
        let mut tx = self.pool.begin().await.map_err(&err)?;
        sqlx::query("INSERT OR IGNORE INTO users (name, created_ms) VALUES (?, ?)")
            .bind(user)
            .bind(now_ms())
            .execute(&mut *tx)
            .await
            .map_err(&err)?;
        sqlx::query(
            "INSERT INTO tokens (hash, session_id, user_name, role, created_ms) VALUES (?, ?, ?, ?, ?)",
        )
        .bind(hash_token(&token))
        .bind(session)
        .bind(user)
        .bind(role.as_str())
        .bind(now_ms())
        .execute(&mut *tx)
        .await
        .map_err(&err)?;
        tx.commit().await.map_err(&err)?;
        Ok(token)
    }

    /// Revokes a token; an error when it is unknown.
    pub async fn revoke_token(&self, token: &str) -> Result<()> {
        let done =
            sqlx::query("UPDATE tokens SET revoked_ms = ? WHERE hash = ? AND revoked_ms IS NULL")
                .bind(now_ms())
                .bind(hash_token(token))
                .execute(&self.pool)
                .await
                .map_err(self.db_error("revoke token"))?;
        if done.rows_affected() == 0 {
            return Err(StorageError::NotFound {
                what: "token (or already revoked)",
                id: token.chars().take(7).collect::<String>() + "…",
            });
        }
        Ok(())
    }

    /// Who a token grants access to, unless it is unknown or revoked.
    pub async fn check_token(&self, token: &str) -> Result<Option<Grant>> {
        let err = self.db_error("check token");
        let row = sqlx::query(
            "SELECT session_id, user_name, role FROM tokens WHERE hash = ? AND revoked_ms IS NULL",
        )
        .bind(hash_token(token))
        .fetch_optional(&self.pool)
        .await
        .map_err(&err)?;
        row.map(|r| {
            let role: String = r.try_get(2).map_err(&err)?;
            Ok(Grant {
                session: r.try_get(0).map_err(&err)?,
                user: r.try_get(1).map_err(&err)?,
                role: Role::parse(&role)?,
            })
        })
        .transpose()
    }

    /// Closes the pool (checkpointing the WAL).
    pub async fn close(&self) {
        self.pool.close().await;
    }
}

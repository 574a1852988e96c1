//! Where the relay keeps sessions: the [`LogStore`] trait (implemented by the app over SQLite, and by
//! the PostgreSQL fleet later), and loading a session document from it: the latest snapshot, then
//! the changes stored after it; new snapshots as the log grows. This crate does not depend on the
//! storage crate: the app wires them together.

use crate::{Result, SessionDoc, SyncError};
use hairbrush_core::session::ActorId;
use std::future::Future;

/// A snapshot is stored once this many ops arrived since the last one, or a quarter of the ops the
/// last one held if that is more ([`snapshot_due`]).
pub const SNAPSHOT_EVERY_OPS: i64 = 1000;

/// Whether a document of `n` ops whose last snapshot held `last` is due a new one. The interval
/// grows with the document (a quarter of it past 4,000 ops): a save costs time in proportion to the
/// whole document, so a fixed interval would make a long session's snapshots cost the square of
/// its length, while loading still replays at most a fifth of the log after the snapshot.
pub fn snapshot_due(n: i64, last: i64) -> bool {
    n - last >= SNAPSHOT_EVERY_OPS.max(last / 4)
}

/// Errors of a store, as text (the store's own error type stays with the store).
pub type StoreResult<T> = std::result::Result<T, String>;

/// One stored change.
#[derive(Clone, Debug)]
pub struct StoredChange {
    /// Its sequence number in the session's log (from 1).
    pub seq: i64,
    /// Automerge change bytes.
    pub bytes: Vec<u8>,
}

/// A stored snapshot of the whole document.
#[derive(Clone, Debug)]
pub struct StoredSnapshot {
    /// The last change it contains.
    pub upto_seq: i64,
    /// Ops it contains.
    pub n_ops: i64,
    /// `SessionDoc::save` bytes.
    pub bytes: Vec<u8>,
}

/// What a token allows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// Edits, and sets the head and the model.
    Owner,
    /// Edits.
    Editor,
    /// Reads and replays; never writes.
    Viewer,
}

impl Role {
    /// "owner", "editor", "viewer".
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Owner => "owner",
            Role::Editor => "editor",
            Role::Viewer => "viewer",
        }
    }

    /// Whether changes from this role are accepted.
    pub fn can_write(self) -> bool {
        !matches!(self, Role::Viewer)
    }
}

/// A valid token: whose, for which session, with which role.
#[derive(Clone, Debug)]
pub struct Grant {
    /// Session id.
    pub session: String,
    /// User name.
    pub user: String,
    /// Role.
    pub role: Role,
}

/// Durable storage of session logs and tokens, as the relay needs it.
pub trait LogStore: Send + Sync + 'static {
    /// The latest snapshot of a session, if any.
    fn latest_snapshot(
        &self,
        session: &str,
    ) -> impl Future<Output = StoreResult<Option<StoredSnapshot>>> + Send;
    /// A session's changes after `after_seq`, in order.
    fn changes_after(
        &self,
        session: &str,
        after_seq: i64,
    ) -> impl Future<Output = StoreResult<Vec<StoredChange>>> + Send;
    /// Appends `(bytes, n_ops)` changes to several sessions in one durable transaction; returns
    /// each session's new sequence numbers once it is durable. All or nothing.
    fn append_batch(
        &self,
        batch: &[BatchEntry<'_>],
    ) -> impl Future<Output = StoreResult<Vec<Vec<i64>>>> + Send;
    /// Stores a snapshot.
    fn save_snapshot(
        &self,
        session: &str,
        snapshot: StoredSnapshot,
    ) -> impl Future<Output = StoreResult<()>> + Send;
    /// The grant of a token, or `None` when it is unknown or revoked.
    fn check_token(&self, token: &str) -> impl Future<Output = StoreResult<Option<Grant>>> + Send;
}

/// One session's part of a batch append: the session id and its `(change bytes, n_ops)`.
pub type BatchEntry<'a> = (&'a str, &'a [(&'a [u8], i64)]);

/// A session document loaded from storage, with where its log ends.
#[derive(Debug)]
pub struct LoadedSession {
    /// The document.
    pub doc: SessionDoc,
    /// Sequence number of the last change read.
    pub last_seq: i64,
    /// Ops in the latest snapshot.
    pub snapshot_ops: i64,
}

/// Loads session `session` as replica `actor`: the latest snapshot and the changes after it, or
/// every change when the snapshot is unreadable (with a warning on stderr).
pub async fn load_session(
    store: &impl LogStore,
    session: &str,
    actor: ActorId,
) -> Result<LoadedSession> {
    let snapshot = store
        .latest_snapshot(session)
        .await
        .map_err(SyncError::Storage)?;
    let after = snapshot.as_ref().map_or(0, |s| s.upto_seq);
    let changes = store
        .changes_after(session, after)
        .await
        .map_err(SyncError::Storage)?;
    if snapshot.is_none() && changes.is_empty() {
        return Err(SyncError::NotASession(format!(
            "session {session} has no stored log"
        )));
    }
    let mut last_seq = changes.last().map_or(after, |c| c.seq);
    let loaded = SessionDoc::load_with_changes(
        snapshot.as_ref().map(|s| s.bytes.as_slice()),
        changes.iter().map(|c| c.bytes.as_slice()),
        actor,
    );
    let (doc, snapshot_ops) = match (loaded, &snapshot) {
        (Ok(doc), Some(s)) => (doc, s.n_ops),
        (Ok(doc), None) => (doc, 0),
        (Err(e), Some(_)) => {
            eprintln!(
                "warning: snapshot of session {session} unreadable ({e}); loading all changes"
            );
            let all = store
                .changes_after(session, 0)
                .await
                .map_err(SyncError::Storage)?;
            last_seq = all.last().map_or(0, |c| c.seq);
            let doc =
                SessionDoc::load_with_changes(None, all.iter().map(|c| c.bytes.as_slice()), actor)?;
            (doc, 0)
        }
        (Err(e), None) => return Err(e),
    };
    Ok(LoadedSession {
        doc,
        last_seq,
        snapshot_ops,
    })
}

/// Stores a snapshot when one is due ([`snapshot_due`]).
pub async fn maybe_snapshot(
    store: &impl LogStore,
    session: &str,
    loaded: &mut LoadedSession,
) -> Result<()> {
    let n = loaded.doc.ops().len() as i64;
    if snapshot_due(n, loaded.snapshot_ops) {
        store
            .save_snapshot(
                session,
                StoredSnapshot {
                    upto_seq: loaded.last_seq,
                    n_ops: n,
                    bytes: loaded.doc.save(),
                },
            )
            .await
            .map_err(SyncError::Storage)?;
        loaded.snapshot_ops = n;
    }
    Ok(())
}

static SNAPSHOT_SAVES: tokio::sync::Semaphore = tokio::sync::Semaphore::const_new(1);

/// [`maybe_snapshot`] without stalling the caller: when a snapshot is due, the document is copied
/// here (microseconds) and saved and stored on tokio's blocking pool (a save takes ~11 ms at 1,000
/// ops and ~40 ms at 4,000, `cargo bench -p hairbrush-sync --bench doc -- snapshot`; on a relay's
/// task that stalled every room of the thread). Failures are reported on stderr: a snapshot only
/// speeds up loading, the log stays complete without it.
pub fn snapshot_in_background<S: LogStore>(
    store: &std::sync::Arc<S>,
    session: &str,
    loaded: &mut LoadedSession,
) {
    // Rooms that started together would all come due together: each session waits up to half an
    // interval more, by a fixed amount of its own (from the stable hash of its id).
    let stagger = ActorId::for_name(session)
        .0
        .iter()
        .take(8)
        .fold(0u64, |h, b| (h << 8) | u64::from(*b))
        % (SNAPSHOT_EVERY_OPS as u64 / 2);
    let n = loaded.doc.ops().len() as i64;
    if !snapshot_due(n - stagger as i64, loaded.snapshot_ops) {
        return;
    }
    loaded.snapshot_ops = n;
    let (copy, upto_seq) = (loaded.doc.copy(), loaded.last_seq);
    let (store, session) = (store.clone(), session.to_string());
    tokio::spawn(async move {
        // One save at a time: a burst of due rooms takes one core for a while, not all of them.
        let Ok(_turn) = SNAPSHOT_SAVES.acquire().await else {
            return;
        };
        let bytes = match tokio::task::spawn_blocking(move || copy.save()).await {
            Ok(b) => b,
            Err(e) => {
                eprintln!("warning: snapshot of session {session} failed: {e}");
                return;
            }
        };
        let snapshot = StoredSnapshot {
            upto_seq,
            n_ops: n,
            bytes,
        };
        if let Err(e) = store.save_snapshot(&session, snapshot).await {
            eprintln!("warning: snapshot of session {session} failed: {e}");
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn snapshots_come_every_thousand_ops_then_every_quarter_of_the_document() {
        assert!(!snapshot_due(999, 0));
        assert!(snapshot_due(1000, 0));
        assert!(!snapshot_due(4999, 4000));
        assert!(snapshot_due(5000, 4000));
        assert!(!snapshot_due(9999, 8000));
        assert!(snapshot_due(10_000, 8000));
        // From one snapshot to the next, loading replays at most a fifth of the log.
        let mut last = 0;
        for n in 1..200_000 {
            if snapshot_due(n, last) {
                last = n;
            }
            assert!(
                (n - last) * 5 <= n.max(5 * SNAPSHOT_EVERY_OPS),
                "{n} {last}"
            );
        }
    }
}

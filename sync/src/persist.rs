//! A session document from storage: the latest snapshot, then the changes stored after it; and new
//! snapshots as the log grows.

use crate::{Result, SessionDoc};
use hairbrush_core::session::ActorId;
use hairbrush_storage::{Snapshot, Store};

/// A snapshot is stored once this many ops arrived since the last one.
pub const SNAPSHOT_EVERY_OPS: i64 = 1000;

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
pub async fn load_session(store: &Store, session: &str, actor: ActorId) -> Result<LoadedSession> {
    store.session(session).await?;
    let snapshot = store.latest_snapshot(session).await?;
    let after = snapshot.as_ref().map_or(0, |s| s.upto_seq);
    let changes = store.changes_after(session, after).await?;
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
            let all = store.changes_after(session, 0).await?;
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

/// Stores a snapshot when [`SNAPSHOT_EVERY_OPS`] ops arrived since the last one.
pub async fn maybe_snapshot(
    store: &Store,
    session: &str,
    loaded: &mut LoadedSession,
) -> Result<()> {
    let n = loaded.doc.ops().len() as i64;
    if n - loaded.snapshot_ops >= SNAPSHOT_EVERY_OPS {
        store
            .save_snapshot(
                session,
                &Snapshot {
                    upto_seq: loaded.last_seq,
                    n_ops: n,
                    bytes: loaded.doc.save(),
                },
            )
            .await?;
        loaded.snapshot_ops = n;
    }
    Ok(())
}

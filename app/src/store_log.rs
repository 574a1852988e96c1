//! The relay's [`LogStore`] over the SQLite [`Store`]: the app is the only crate that wires
//! storage and sync together.

use hairbrush_storage::{Role as StoreRole, Snapshot, Store};
use hairbrush_sync::persist::{
    BatchEntry, Grant, LogStore, Role, StoreResult, StoredChange, StoredSnapshot,
};

/// A [`Store`] as the relay's log store.
#[derive(Clone, Debug)]
pub struct SqliteLog(pub Store);

impl LogStore for SqliteLog {
    async fn latest_snapshot(&self, session: &str) -> StoreResult<Option<StoredSnapshot>> {
        Ok(self
            .0
            .latest_snapshot(session)
            .await
            .map_err(|e| e.to_string())?
            .map(|s| StoredSnapshot {
                upto_seq: s.upto_seq,
                n_ops: s.n_ops,
                bytes: s.bytes,
            }))
    }

    async fn changes_after(&self, session: &str, after_seq: i64) -> StoreResult<Vec<StoredChange>> {
        Ok(self
            .0
            .changes_after(session, after_seq)
            .await
            .map_err(|e| e.to_string())?
            .into_iter()
            .map(|c| StoredChange {
                seq: c.seq,
                bytes: c.bytes,
            })
            .collect())
    }

    async fn append_batch(&self, batch: &[BatchEntry<'_>]) -> StoreResult<Vec<Vec<i64>>> {
        self.0.append_batch(batch).await.map_err(|e| e.to_string())
    }

    async fn save_snapshot(&self, session: &str, snapshot: StoredSnapshot) -> StoreResult<()> {
        self.0
            .save_snapshot(
                session,
                &Snapshot {
                    upto_seq: snapshot.upto_seq,
                    n_ops: snapshot.n_ops,
                    bytes: snapshot.bytes,
                },
            )
            .await
            .map_err(|e| e.to_string())
    }

    async fn check_token(&self, token: &str) -> StoreResult<Option<Grant>> {
        Ok(self
            .0
            .check_token(token)
            .await
            .map_err(|e| e.to_string())?
            .map(|g| Grant {
                session: g.session,
                user: g.user,
                role: match g.role {
                    StoreRole::Owner => Role::Owner,
                    StoreRole::Editor => Role::Editor,
                    StoreRole::Viewer => Role::Viewer,
                },
            }))
    }
}

//! The relay when storage is slow or fails: nothing leaves the server before it is durable (a
//! change sent while the one before it waits for storage waits too, and both arrive in order), and
//! when a write fails, nothing of it or of what was sent behind it (which may depend on it) is
//! stored or forwarded, the sender is told, and the room goes on from what is stored. The log is
//! checked row by row: a change stored without one it depends on would show in no op list.

use hairbrush_app::store_log::SqliteLog;
use hairbrush_core::session::{ActorId, OpMaker};
use hairbrush_storage::{Role, Store};
use hairbrush_sync::client::Client;
use hairbrush_sync::persist::{
    BatchEntry, Grant, LogStore, StoreResult, StoredChange, StoredSnapshot,
};
use hairbrush_sync::relay::{Relay, RelayConfig};
use hairbrush_tests::collab::{
    check_converged, client, create_session, guide_at, serve_on_loopback, stored_ops, temp_dir,
};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};
use tokio::sync::watch;

/// SQLite behind a gate: appends wait while it is shut, and the next ones can be made to fail.
struct Gated {
    inner: SqliteLog,
    open: watch::Sender<bool>,
    /// Appends still to fail (the writer retries a failed group request by request).
    fail: AtomicUsize,
    /// Appends that reached the store (waiting at the gate or done).
    entered: AtomicUsize,
}

/// The relay's handle on the shared [`Gated`] store.
#[derive(Clone)]
struct Gate(Arc<Gated>);

impl std::ops::Deref for Gate {
    type Target = Gated;
    fn deref(&self) -> &Gated {
        &self.0
    }
}

impl LogStore for Gate {
    async fn latest_snapshot(&self, session: &str) -> StoreResult<Option<StoredSnapshot>> {
        self.inner.latest_snapshot(session).await
    }
    async fn changes_after(&self, session: &str, after_seq: i64) -> StoreResult<Vec<StoredChange>> {
        self.inner.changes_after(session, after_seq).await
    }
    async fn append_batch(&self, batch: &[BatchEntry<'_>]) -> StoreResult<Vec<Vec<i64>>> {
        self.entered.fetch_add(1, Ordering::SeqCst);
        let mut open = self.open.subscribe();
        let _ = open.wait_for(|o| *o).await;
        if self
            .fail
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| n.checked_sub(1))
            .is_ok()
        {
            return Err("disk full (a test's store)".into());
        }
        self.inner.append_batch(batch).await
    }
    async fn save_snapshot(&self, session: &str, snapshot: StoredSnapshot) -> StoreResult<()> {
        self.inner.save_snapshot(session, snapshot).await
    }
    async fn check_token(&self, token: &str) -> StoreResult<Option<Grant>> {
        self.inner.check_token(token).await
    }
}

async fn until(what: &str, mut done: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !done() {
        assert!(t0.elapsed() < Duration::from_secs(20), "timed out: {what}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// How many changes the session's log holds.
async fn stored_changes(db: &std::path::Path, session: &str) -> usize {
    let store = Store::open(db).await.expect("store");
    let n = store
        .changes_after(session, 0)
        .await
        .expect("changes")
        .len();
    store.close().await;
    n
}

fn submit_guide(c: &Client, actor: ActorId, user: &str, x: f32) {
    let ops = c.state().doc.ops().to_vec();
    let op = OpMaker::resume(actor, &ops).op(user, 0, guide_at(x));
    c.submit(&[op]).expect("submit");
}

/// Shuts the gate, sends a guide, waits until its write reaches the store (and waits there), sends
/// a second guide behind it and gives the relay time to handle it. The gate stays shut.
async fn two_behind_the_gate(store: &Gate, c: &Client, actor: ActorId, xs: [f32; 2]) {
    store.open.send_replace(false);
    let entered = store.entered.load(Ordering::SeqCst);
    submit_guide(c, actor, "ana", xs[0]);
    until("the first write reaches the store", || {
        store.entered.load(Ordering::SeqCst) > entered
    })
    .await;
    submit_guide(c, actor, "ana", xs[1]);
    tokio::time::sleep(Duration::from_millis(300)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn nothing_leaves_before_it_is_durable_and_a_failed_write_stores_nothing_that_depends_on_it()
{
    let dir = temp_dir("storage-gate").expect("temp dir");
    let db = dir.join("relay.sqlite");
    let (session, tokens) = create_session(&db, &[("ana", Role::Editor), ("bo", Role::Editor)])
        .await
        .expect("session");
    let genesis = stored_ops(&db, &session).await.expect("ops").len();
    let (open, _) = watch::channel(true);
    let store = Gate(Arc::new(Gated {
        inner: SqliteLog(Store::open(&db).await.expect("store")),
        open,
        fail: AtomicUsize::new(0),
        entered: AtomicUsize::new(0),
    }));
    let relay = Relay::new(store.clone(), RelayConfig::default(), None);
    let url = serve_on_loopback(&relay, &session).await.expect("serve");
    let (ana_actor, bo_actor) = (ActorId::for_name("ana-1"), ActorId::for_name("bo-1"));
    let ana = client(&url, &tokens[0], ana_actor).expect("ana");
    let bo = client(&url, &tokens[1], bo_actor).expect("bo");
    for c in [&ana, &bo] {
        c.wait_caught_up(Duration::from_secs(10))
            .await
            .expect("joins");
    }

    // 1. Two changes, the second sent while the first waits at the gate: neither reaches the
    //    other client or is acknowledged until the store lets them through, then both in order.
    two_behind_the_gate(&store, &ana, ana_actor, [0.1, 0.2]).await;
    assert_eq!(bo.state().doc.ops().len(), genesis, "nothing forwarded");
    assert_eq!(ana.state().pending.len(), 2, "nothing acknowledged");
    store.open.send_replace(true);
    ana.wait_caught_up(Duration::from_secs(10))
        .await
        .expect("both acknowledged");
    until("bo receives both", || {
        bo.state().doc.ops().len() == genesis + 2
    })
    .await;
    assert_eq!(
        stored_ops(&db, &session).await.expect("ops").len(),
        genesis + 2
    );
    check_converged(&db, &session, &[&ana, &bo])
        .await
        .expect("converged");

    let changes_before = stored_changes(&db, &session).await;
    // 2. The held write fails: the change sent behind it (which depends on it) is not stored
    //    either, nothing of either is forwarded, and the sender is told.
    // The group commit fails, then the same request alone.
    store.fail.store(2, Ordering::SeqCst);
    two_behind_the_gate(&store, &ana, ana_actor, [0.3, 0.4]).await;
    store.open.send_replace(true);
    let refused = ana.wait_caught_up(Duration::from_secs(10)).await;
    assert!(
        refused
            .as_ref()
            .is_err_and(|e| e.contains("storage failed")),
        "ana is told: {refused:?}"
    );
    tokio::time::sleep(Duration::from_millis(300)).await;
    // The log's rows, not the ops a load makes of them: a change stored without the one it
    // depends on would be held back by automerge and show in no op list.
    assert_eq!(
        stored_changes(&db, &session).await,
        changes_before,
        "neither write was stored"
    );
    let stored = stored_ops(&db, &session).await.expect("ops");
    assert_eq!(stored.len(), genesis + 2);
    assert_eq!(bo.state().doc.ops().len(), genesis + 2, "nothing forwarded");

    // 3. The room goes on from what is stored: a new connection of ana writes again, and every
    //    replica agrees with the database.
    let ana2_actor = ActorId::for_name("ana-2");
    let ana2 = client(&url, &tokens[0], ana2_actor).expect("ana again");
    ana2.wait_caught_up(Duration::from_secs(10))
        .await
        .expect("joins");
    submit_guide(&ana2, ana2_actor, "ana", 0.5);
    ana2.wait_caught_up(Duration::from_secs(10))
        .await
        .expect("acknowledged");
    until("bo receives it", || {
        bo.state().doc.ops().len() == genesis + 3
    })
    .await;
    check_converged(&db, &session, &[&ana2, &bo])
        .await
        .expect("converged");
}

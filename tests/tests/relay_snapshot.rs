//! The relay snapshots a busy room off the room's task: after enough ops a snapshot is stored, and
//! the snapshot plus the changes stored after the one it names load to the document the whole log
//! gives.

use hairbrush_core::session::{ActorId, OpMaker};
use hairbrush_storage::{Role, Store};
use hairbrush_sync::SessionDoc;
use hairbrush_sync::client::{Client, ClientConfig};
use hairbrush_sync::persist::SNAPSHOT_EVERY_OPS;
use hairbrush_sync::relay::RelayConfig;
use hairbrush_tests::collab::{Room, guide_at, stored_ops};
use std::time::Duration;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_busy_room_is_snapshotted_and_the_snapshot_matches_the_log() {
    let room = Room::open(
        "relay-snapshot",
        &[("bo", Role::Editor)],
        RelayConfig::default(),
    )
    .await
    .expect("room");
    let (db, session) = (&room.db, &room.session);
    let actor = ActorId::for_name("bo-device");
    let mut cfg = ClientConfig::new(room.url(), &room.tokens[0], actor);
    cfg.apply_remote = false;
    let bo = Client::connect(cfg, None).expect("bo");
    bo.wait_caught_up(Duration::from_secs(10))
        .await
        .expect("bo joins");
    // Twice the interval, in changes of 50 ops: past any session's staggered due point.
    let mut maker = OpMaker::resume(actor, bo.state().doc.ops());
    // Ops `ns` as one change.
    let mut send = |ns: std::ops::Range<u32>| {
        let ops: Vec<_> = ns
            .map(|n| maker.op("bo", u64::from(n), guide_at(0.001 * n as f32)))
            .collect();
        let prepared = bo.prepare(&ops).expect("prepare");
        bo.send_prepared(prepared).expect("send");
    };
    let total = 2 * SNAPSHOT_EVERY_OPS as u32;
    for c in 0..total / 50 {
        send(c * 50..c * 50 + 50);
    }
    bo.wait_caught_up(Duration::from_secs(30))
        .await
        .expect("every change acknowledged");
    // The save runs in the background: wait for it.
    let store = Store::open(db).await.expect("store");
    let mut snapshot = None;
    for _ in 0..100 {
        snapshot = store.latest_snapshot(session).await.expect("read");
        if snapshot.is_some() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    store.close().await;
    let snapshot = snapshot.expect("a snapshot was stored");
    // Then a few more ops, fewer than the interval: changes after the snapshot that loading must
    // add to it. (Sent together, the first ops can all reach the room in one batch, and its only
    // snapshot would then hold every op.)
    send(total..total + 20);
    bo.wait_caught_up(Duration::from_secs(30))
        .await
        .expect("the last change acknowledged");
    assert!(snapshot.n_ops >= SNAPSHOT_EVERY_OPS, "{}", snapshot.n_ops);
    let mut via_snapshot =
        SessionDoc::load(&snapshot.bytes, ActorId::for_name("checker")).expect("loads");
    assert_eq!(via_snapshot.ops().len() as i64, snapshot.n_ops);
    let in_snapshot: Vec<_> = via_snapshot.ops().iter().map(|o| o.id).collect();
    // The snapshot and the changes after it give the very document the whole log gives.
    let store = Store::open(db).await.expect("store");
    let after = store
        .changes_after(session, snapshot.upto_seq)
        .await
        .expect("changes after");
    for c in &after {
        via_snapshot.apply_changes(&c.bytes).expect("applies");
    }
    store.drop_snapshots(session).await.expect("drop");
    store.close().await;
    let from_log = stored_ops(db, session).await.expect("every change");
    assert!(from_log.len() as u32 > total, "{}", from_log.len());
    assert!((snapshot.n_ops as usize) < from_log.len());
    assert_eq!(via_snapshot.ops(), from_log.as_slice());
    let logged: std::collections::BTreeSet<_> = from_log.iter().map(|o| o.id).collect();
    assert!(in_snapshot.iter().all(|id| logged.contains(id)));
    drop(room);
}

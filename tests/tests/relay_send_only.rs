//! Send-only clients and changes made ahead: a send-only client prepares changes (they enter its
//! document at once), sends them later in order, and the relay stores them; a full replica may
//! not prepare (its sync would leak them early).

use hairbrush_core::session::{ActorId, OpMaker};
use hairbrush_storage::Role;
use hairbrush_sync::client::{Client, ClientConfig};
use hairbrush_sync::relay::RelayConfig;
use hairbrush_tests::collab::{Room, client, guide_at, stored_ops};
use std::time::Duration;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn prepared_changes_of_a_send_only_client_are_stored_in_order() {
    let room = Room::open(
        "send-only",
        &[("ana", Role::Editor), ("bo", Role::Editor)],
        RelayConfig::default(),
    )
    .await
    .expect("room");
    let (db, session, tokens) = (&room.db, &room.session, &room.tokens);
    let url = room.url();

    // A full replica may not prepare.
    let ana_actor = ActorId::for_name("ana-device");
    let ana = client(&url, &tokens[0], ana_actor).expect("ana");
    ana.wait_caught_up(Duration::from_secs(10))
        .await
        .expect("ana joins");
    let op = OpMaker::resume(ana_actor, ana.state().doc.ops()).op("ana", 1, guide_at(0.0));
    let refused = ana
        .prepare(&[op])
        .expect_err("a full replica prepares nothing");
    assert!(refused.contains("send-only"), "{refused}");

    // A send-only client prepares three changes, then sends them.
    let bo_actor = ActorId::for_name("bo-device");
    let mut cfg = ClientConfig::new(&url, &tokens[1], bo_actor);
    cfg.apply_remote = false;
    let bo = Client::connect(cfg, None).expect("bo");
    bo.wait_caught_up(Duration::from_secs(10))
        .await
        .expect("bo joins");
    let mut maker = OpMaker::resume(bo_actor, bo.state().doc.ops());
    let mut prepared = Vec::new();
    let mut ids = Vec::new();
    for k in 1..=3u32 {
        let op = maker.op("bo", u64::from(k), guide_at(0.05 * k as f32));
        ids.push(op.id);
        prepared.push(bo.prepare(&[op]).expect("prepare"));
    }
    // Nothing has left yet.
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert!(
        stored_ops(db, session)
            .await
            .expect("stored")
            .iter()
            .all(|o| !ids.contains(&o.id)),
        "a prepared change was sent before its time"
    );
    for p in prepared {
        bo.send_prepared(p).expect("send");
    }
    bo.wait_caught_up(Duration::from_secs(10))
        .await
        .expect("bo's changes are acknowledged");
    let stored: Vec<_> = stored_ops(db, session)
        .await
        .expect("stored")
        .iter()
        .map(|o| o.id)
        .filter(|id| ids.contains(id))
        .collect();
    assert_eq!(stored, ids);
    assert_eq!(bo.state().acked_ops, ids);
    ana.close().await;
    bo.close().await;
}

//! Send-only clients and changes made ahead: a send-only client prepares changes (they enter its
//! document at once), sends them later in order, and the relay stores them; a full replica may
//! not prepare (its sync would leak them early).

use hairbrush_core::glam::Vec3;
use hairbrush_core::session::{ActorId, OpBody, OpMaker};
use hairbrush_storage::Role;
use hairbrush_sync::client::{Client, ClientConfig};
use hairbrush_sync::relay::RelayConfig;
use hairbrush_tests::collab::{Server, client, create_session, stored_ops, temp_dir};
use std::time::Duration;

fn stroke(k: u32) -> OpBody {
    let x = 0.05 * k as f32;
    OpBody::free_guide(vec![Vec3::new(x, 8.4, 0.6), Vec3::new(x + 0.05, 8.0, 0.8)])
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn prepared_changes_of_a_send_only_client_are_stored_in_order() {
    let dir = temp_dir("send-only").expect("dir");
    let db = dir.join("r.sqlite");
    let (session, tokens) = create_session(&db, &[("ana", Role::Editor), ("bo", Role::Editor)])
        .await
        .expect("session");
    let server = Server::start(&db, None, RelayConfig::default()).expect("server");
    let url = server.url(&session);

    // A full replica may not prepare.
    let ana_actor = ActorId::for_name("ana-device");
    let ana = client(&url, &tokens[0], ana_actor).expect("ana");
    ana.wait_caught_up(Duration::from_secs(10))
        .await
        .expect("ana joins");
    let op = OpMaker::resume(ana_actor, ana.state().doc.ops()).op("ana", 1, stroke(0));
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
    for k in 1..=3 {
        let op = maker.op("bo", u64::from(k), stroke(k));
        ids.push(op.id);
        prepared.push(bo.prepare(&[op]).expect("prepare"));
    }
    // Nothing has left yet.
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert!(
        stored_ops(&db, &session)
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
    let stored: Vec<_> = stored_ops(&db, &session)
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

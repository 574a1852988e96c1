//! Presence and timeouts: a user's pose, cursor and stroke in progress reach the others of the room
//! and are never stored; NaN presence is refused; a leaving user is announced; a silent connection is
//! closed after the idle timeout with a reason.

use futures_util::StreamExt;
use hairbrush_core::session::ActorId;
use hairbrush_storage::Role;
use hairbrush_sync::client::{Client, ClientConfig, ClientEvent, Observer};
use hairbrush_sync::protocol::{Message, Presence, close};
use hairbrush_sync::relay::RelayConfig;
use hairbrush_tests::collab::{Room, Server, client, create_session, stored_ops, temp_dir};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio_tungstenite::tungstenite::Message as Ws;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

#[derive(Debug, Clone, PartialEq)]
enum Seen {
    Presence(String, Presence),
    Left(String),
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn presence_is_relayed_never_stored_and_leaving_is_announced() {
    let dir = temp_dir("presence").expect("dir");
    let db = dir.join("r.sqlite");
    let (session, tokens) = create_session(&db, &[("ana", Role::Editor), ("bo", Role::Viewer)])
        .await
        .expect("session");
    let server = Server::start(&db, None, RelayConfig::default()).expect("server");
    let url = server.url(&session);
    let seen = Arc::new(Mutex::new(Vec::new()));
    let log = seen.clone();
    let observer: Observer = Arc::new(move |e: &ClientEvent<'_>| {
        let mut l = log.lock().expect("lock");
        match e {
            ClientEvent::Presence { user, presence, .. } => {
                l.push(Seen::Presence(user.to_string(), (*presence).clone()))
            }
            ClientEvent::PeerLeft { user, .. } => l.push(Seen::Left(user.to_string())),
            _ => {}
        }
    });
    let bo = Client::connect(
        ClientConfig::new(&url, &tokens[1], ActorId::for_name("bo")),
        Some(observer),
    )
    .expect("bo");
    bo.wait_caught_up(Duration::from_secs(10))
        .await
        .expect("bo joins");
    let ana = client(&url, &tokens[0], ActorId::for_name("ana")).expect("ana");
    ana.wait_caught_up(Duration::from_secs(10))
        .await
        .expect("ana joins");
    let p = Presence {
        pose: Some([0.0, 9.0, 3.0, 0.0, 0.0, 0.0, 1.0]),
        cursor: Some([0.1, 8.4, 0.6]),
        stroke: vec![[0.1, 8.4, 0.6], [0.12, 8.2, 0.7]],
    };
    ana.send_presence(p.clone()).expect("valid presence");
    let want = Seen::Presence("ana".into(), p);
    for _ in 0..200 {
        if seen.lock().expect("lock").contains(&want) {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert!(
        seen.lock().expect("lock").contains(&want),
        "bo saw ana's presence"
    );
    assert!(
        ana.send_presence(Presence {
            cursor: Some([f32::NAN, 0.0, 0.0]),
            ..Presence::default()
        })
        .is_err(),
        "the library refuses NaN presence"
    );
    assert_eq!(
        stored_ops(&db, &session).await.expect("ops").len(),
        2,
        "presence is not stored"
    );
    ana.close().await;
    for _ in 0..200 {
        if seen
            .lock()
            .expect("lock")
            .contains(&Seen::Left("ana".into()))
        {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert!(
        seen.lock()
            .expect("lock")
            .contains(&Seen::Left("ana".into()))
    );
    bo.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn nan_presence_and_silent_connections_are_closed_with_reasons() {
    let cfg = RelayConfig {
        idle_timeout: Duration::from_millis(400),
        ..RelayConfig::default()
    };
    let room = Room::open("idle", &[("ana", Role::Editor)], cfg)
        .await
        .expect("room");
    let (server, session, tokens) = (&room.server, &room.session, &room.tokens);
    let connect = || async {
        let mut request = server.url(session).into_client_request().expect("request");
        request.headers_mut().insert(
            "authorization",
            format!("Bearer {}", tokens[0]).parse().expect("header"),
        );
        let tcp = tokio::net::TcpStream::connect(server.addr)
            .await
            .expect("tcp");
        tokio_tungstenite::client_async(request, tcp)
            .await
            .expect("upgrade")
            .0
    };
    let close_of = |mut ws: tokio_tungstenite::WebSocketStream<tokio::net::TcpStream>| async move {
        loop {
            match tokio::time::timeout(Duration::from_secs(5), ws.next()).await {
                Ok(Some(Ok(Ws::Close(Some(f))))) => {
                    return (u16::from(f.code), f.reason.to_string());
                }
                Ok(Some(Ok(_))) => {}
                other => panic!("no close frame: {other:?}"),
            }
        }
    };
    let mut ws = connect().await;
    let nan = Message::Presence(Presence {
        stroke: vec![[0.0, f32::INFINITY, 0.0]],
        ..Presence::default()
    });
    futures_util::SinkExt::send(&mut ws, Ws::Binary(nan.encode().into()))
        .await
        .expect("send");
    let (code, reason) = close_of(ws).await;
    assert_eq!(code, close::INVALID_MESSAGE);
    assert!(reason.contains("NaN, infinite"), "{reason}");
    let ws = connect().await;
    let (code, reason) = close_of(ws).await;
    assert_eq!(code, close::IDLE, "{reason}");
    assert!(reason.contains("no message"), "{reason}");
}

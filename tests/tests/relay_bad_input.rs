//! The relay under bad input: garbage frames, text frames, oversized messages, invalid automerge
//! bytes, NaN/∞ and giant strokes, forged ops, bad and revoked tokens (a live connection whose
//! token is revoked is closed), viewer writes, a flood and a client that stops reading. Each gets a clear error (an HTTP refusal before the upgrade, or an
//! error message and a close code with a reason), nothing refused is stored, and the server keeps
//! serving a well-behaved client of the same session throughout.

use futures_util::{SinkExt, StreamExt};
use hairbrush_app::store_log::SqliteLog;
use hairbrush_core::glam::Vec3;
use hairbrush_core::session::{ActorId, Op, OpBody, OpId, OpMaker, StripId};
use hairbrush_storage::{Role, Store};
use hairbrush_sync::SessionDoc;
use hairbrush_sync::client::Client;
use hairbrush_sync::persist::{Grant, Role as GrantRole};
use hairbrush_sync::protocol::{Message, close};
use hairbrush_sync::relay::{Relay, RelayConfig, WireOut};
use hairbrush_tests::collab::{
    Server, client, create_session, serve_on_loopback, stored_ops, temp_dir,
};
use std::path::PathBuf;
use std::time::Duration;
use tokio_tungstenite::tungstenite::Message as Ws;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

type Socket = tokio_tungstenite::WebSocketStream<tokio::net::TcpStream>;

struct Setup {
    _server: Server,
    db: PathBuf,
    session: String,
    url: String,
    /// ana (editor), bo (editor), sup (viewer), own (owner).
    tokens: Vec<String>,
    good: Client,
}

async fn setup(name: &str, cfg: RelayConfig) -> Setup {
    let dir = temp_dir(name).expect("temp dir");
    let db = dir.join("relay.sqlite");
    let (session, tokens) = create_session(
        &db,
        &[
            ("ana", Role::Editor),
            ("bo", Role::Editor),
            ("sup", Role::Viewer),
            ("own", Role::Owner),
        ],
    )
    .await
    .expect("session");
    let server = Server::start(&db, None, cfg).expect("server");
    let url = server.url(&session);
    let good = client(&url, &tokens[1], ActorId::for_name("bo-device")).expect("client");
    good.wait_caught_up(Duration::from_secs(10))
        .await
        .expect("good client joins");
    Setup {
        _server: server,
        db,
        session,
        url,
        tokens,
        good,
    }
}

/// The well-behaved client makes one stroke and sees it acknowledged.
async fn good_client_still_served(s: &Setup, k: u32) {
    let ops = s.good.state().doc.ops().to_vec();
    let op = OpMaker::resume(ActorId::for_name("bo-device"), &ops).op(
        "bo",
        u64::from(k),
        OpBody::free_guide(vec![Vec3::new(0.1, 8.4, 0.6), Vec3::new(0.15, 8.0, 0.8)]),
    );
    s.good.submit(&[op]).expect("submit");
    s.good
        .wait_caught_up(Duration::from_secs(10))
        .await
        .expect("the good client's op is acknowledged");
}

/// A raw WebSocket, or the HTTP status and body that refused it.
async fn raw(url: &str, token: Option<&str>) -> Result<Socket, (u16, String)> {
    let mut request = url.into_client_request().expect("request");
    if let Some(t) = token {
        request.headers_mut().insert(
            "authorization",
            format!("Bearer {t}").parse().expect("header"),
        );
    }
    let host = request.uri().authority().expect("host").to_string();
    let tcp = tokio::net::TcpStream::connect(host).await.expect("tcp");
    match tokio_tungstenite::client_async(request, tcp).await {
        Ok((ws, _)) => Ok(ws),
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => Err((
            r.status().as_u16(),
            r.body()
                .as_ref()
                .map(|b| String::from_utf8_lossy(b).to_string())
                .unwrap_or_default(),
        )),
        Err(e) => Err((0, e.to_string())),
    }
}

/// Reads until the server closes: the messages before, and the close code and reason.
async fn until_close(ws: &mut Socket) -> (Vec<Message>, Option<(u16, String)>) {
    let mut got = Vec::new();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    loop {
        match tokio::time::timeout_at(deadline, ws.next()).await {
            Ok(Some(Ok(Ws::Binary(b)))) => {
                if let Ok(m) = Message::decode(&b) {
                    got.push(m);
                }
            }
            Ok(Some(Ok(Ws::Close(f)))) => {
                return (got, f.map(|f| (u16::from(f.code), f.reason.to_string())));
            }
            Ok(Some(Ok(_))) => {}
            Ok(Some(Err(_))) | Ok(None) | Err(_) => return (got, None),
        }
    }
}

async fn send(ws: &mut Socket, m: Ws) {
    let _ = ws.send(m).await;
}

async fn stored_len(s: &Setup) -> usize {
    stored_ops(&s.db, &s.session).await.expect("stored").len()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_text_and_oversized_frames_get_close_codes_with_reasons() {
    let cfg = RelayConfig {
        max_message_bytes: 256 * 1024,
        max_frame_bytes: 64 * 1024,
        ..RelayConfig::default()
    };
    let s = setup("bad-frames", cfg).await;
    let cases: Vec<(&str, Ws, u16, &str)> = vec![
        (
            "unknown version",
            Ws::Binary(vec![0xde, 0xad, 0xbe, 0xef].into()),
            close::INVALID_MESSAGE,
            "protocol version",
        ),
        (
            "garbage body",
            Ws::Binary(vec![1, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01].into()),
            close::INVALID_MESSAGE,
            "malformed",
        ),
        (
            "empty",
            Ws::Binary(Vec::new().into()),
            close::INVALID_MESSAGE,
            "empty",
        ),
        ("text", Ws::Text("hello".into()), 1003, "binary"),
        ("oversized", Ws::Binary(vec![1u8; 1 << 20].into()), 1009, ""),
        (
            "server-only message",
            Ws::Binary(Message::Ack(vec![[0; 32]]).encode().into()),
            close::INVALID_MESSAGE,
            "does not send ack",
        ),
        (
            "invalid sync bytes",
            Ws::Binary(Message::Sync(vec![0x42, 1, 2, 3]).encode().into()),
            close::INVALID_MESSAGE,
            "invalid sync message",
        ),
    ];
    for (name, frame, code, why) in cases {
        let mut ws = raw(&s.url, Some(&s.tokens[0])).await.expect("connects");
        send(&mut ws, frame).await;
        let (_, closed) = until_close(&mut ws).await;
        let (got, reason) = closed.unwrap_or_else(|| panic!("{name}: no close frame"));
        assert_eq!(got, code, "{name}: close code ({reason})");
        assert!(
            reason.contains(why),
            "{name}: reason {reason:?} lacks {why:?}"
        );
        good_client_still_served(&s, 1).await;
    }
    assert_eq!(
        stored_len(&s).await,
        2 + 7,
        "only the good client's ops are stored"
    );
}

/// A replica of the stored session for crafting changes by hand.
async fn replica(s: &Setup, actor: ActorId) -> SessionDoc {
    let store = Store::open(&s.db).await.expect("store");
    hairbrush_sync::persist::load_session(&SqliteLog(store), &s.session, actor)
        .await
        .expect("load")
        .doc
}

/// Sends one forged change as ana (token 0) and returns the refusal: the error message and the
/// close reason.
async fn refusal(s: &Setup, token: usize, change: Vec<u8>) -> (String, u16, String) {
    let mut ws = raw(&s.url, Some(&s.tokens[token])).await.expect("connects");
    send(
        &mut ws,
        Ws::Binary(Message::Changes(vec![change]).encode().into()),
    )
    .await;
    let (msgs, closed) = until_close(&mut ws).await;
    let error = msgs
        .iter()
        .find_map(|m| match m {
            Message::Error { message, .. } => Some(message.clone()),
            _ => None,
        })
        .unwrap_or_default();
    let (code, reason) = closed.unwrap_or((0, String::new()));
    (error, code, reason)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn invalid_and_forged_ops_are_refused_and_never_stored() {
    // Frames big enough for a stroke of 100,001 points (1.2 MB).
    let cfg = RelayConfig {
        max_frame_bytes: 4 << 20,
        ..RelayConfig::default()
    };
    let s = setup("bad-ops", cfg).await;
    let ana = ActorId::for_name("ana-device");
    let stroke_op = |seq: u64, author: &str, actor: ActorId, body: OpBody| Op {
        id: OpId { actor, seq },
        author: author.into(),
        time_ms: 0,
        body,
    };
    let line = vec![Vec3::new(0.1, 8.4, 0.6), Vec3::new(0.15, 8.0, 0.8)];
    let system_op = stored_ops(&s.db, &s.session).await.expect("ops")[0].id;
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        (
            "NaN point",
            stroke_op(
                1,
                "ana",
                ana,
                OpBody::free_guide(vec![
                    Vec3::new(f32::NAN, 8.0, 0.5),
                    Vec3::new(0.0, 7.0, 0.5),
                ]),
            )
            .encode()
            .expect("encode"),
            "non-finite",
        ),
        (
            "infinite point",
            stroke_op(
                1,
                "ana",
                ana,
                OpBody::free_guide(vec![
                    Vec3::new(0.0, f32::INFINITY, 0.5),
                    Vec3::new(0.0, 7.0, 0.5),
                ]),
            )
            .encode()
            .expect("encode"),
            "non-finite",
        ),
        (
            "giant stroke",
            stroke_op(
                1,
                "ana",
                ana,
                OpBody::free_guide(
                    (0..100_001)
                        .map(|i| Vec3::new(0.0, 8.0, i as f32 * 1e-5))
                        .collect(),
                ),
            )
            .encode()
            .expect("encode"),
            "points",
        ),
        ("garbage op bytes", vec![1, 2, 3, 4, 5], "op"),
        (
            "someone else's name",
            stroke_op(1, "bo", ana, OpBody::free_guide(line.clone()))
                .encode()
                .expect("encode"),
            "authored by",
        ),
        (
            "another actor's id",
            stroke_op(
                1,
                "ana",
                ActorId::for_name("bo-device"),
                OpBody::free_guide(line.clone()),
            )
            .encode()
            .expect("encode"),
            "claims another actor",
        ),
        (
            "undo of another user's op",
            stroke_op(1, "ana", ana, OpBody::Undo { target: system_op })
                .encode()
                .expect("encode"),
            "their own ops",
        ),
        (
            "delete of a strip nobody made",
            stroke_op(
                1,
                "ana",
                ana,
                OpBody::Delete {
                    strips: vec![StripId {
                        op: OpId {
                            actor: ana,
                            seq: 99,
                        },
                        index: 0,
                    }],
                },
            )
            .encode()
            .expect("encode"),
            "no earlier op created",
        ),
        (
            "an editor setting the head",
            stroke_op(
                1,
                "ana",
                ana,
                OpBody::SetHead {
                    head: "other".into(),
                },
            )
            .encode()
            .expect("encode"),
            "owner",
        ),
    ];
    for (name, op_bytes, why) in cases {
        let mut doc = replica(&s, ana).await;
        let change = doc.append_unchecked(vec![op_bytes]).expect("change");
        let (error, code, reason) = refusal(&s, 0, change).await;
        assert_eq!(code, close::REFUSED, "{name}: close {code} {reason}");
        assert!(
            error.contains(why),
            "{name}: the error {error:?} should say {why:?}"
        );
        good_client_still_served(&s, 2).await;
    }
    // Automerge-level garbage in a change.
    let (error, code, _) = refusal(&s, 0, vec![0x85, 0x6f, 0x4a, 0x83, 9, 9, 9, 9, 1, 200]).await;
    assert_eq!(code, close::REFUSED);
    assert!(error.contains("corrupt change"), "{error}");
    // A change that depends on something the server never saw.
    let mut doc = replica(&s, ana).await;
    // The first change is never sent: the second depends on it.
    doc.append_unchecked(vec![
        stroke_op(1, "ana", ana, OpBody::free_guide(line.clone()))
            .encode()
            .expect("encode"),
    ])
    .expect("change");
    let second = doc
        .append_unchecked(vec![
            stroke_op(2, "ana", ana, OpBody::free_guide(line.clone()))
                .encode()
                .expect("encode"),
        ])
        .expect("change");
    let (error, code, _) = refusal(&s, 0, second).await;
    assert_eq!(code, close::REFUSED);
    assert!(error.contains("depends on change"), "{error}");
    // Nothing refused was stored: genesis ops plus the good client's strokes only.
    assert_eq!(stored_len(&s).await, 2 + 9);
    // And the log still folds.
    let ops = stored_ops(&s.db, &s.session).await.expect("ops");
    hairbrush_tests::collab::fold_hash(&ops).expect("the stored log folds");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_refused_change_amid_a_burst_costs_the_others_nothing() {
    // The room checks a batch's changes one message at a time but applies them together; a change
    // that breaks the reference rules only shows once applied. Whether or not it shares a batch
    // with the good client's burst, only it is refused and every other change is stored.
    let s = setup("bad-amid-burst", RelayConfig::default()).await;
    let before = stored_len(&s).await;
    let ana = ActorId::for_name("ana-device");
    let bad = Op {
        id: OpId { actor: ana, seq: 1 },
        author: "ana".into(),
        time_ms: 0,
        body: OpBody::Delete {
            strips: vec![StripId {
                op: OpId {
                    actor: ana,
                    seq: 99,
                },
                index: 0,
            }],
        },
    };
    let change = replica(&s, ana)
        .await
        .append_unchecked(vec![bad.encode().expect("encode")])
        .expect("change");
    let mut ws = raw(&s.url, Some(&s.tokens[0])).await.expect("connects");
    let ops = s.good.state().doc.ops().to_vec();
    let mut maker = OpMaker::resume(ActorId::for_name("bo-device"), &ops);
    const BURST: usize = 300;
    for k in 0..BURST {
        let x = 0.1 + k as f32 * 1e-3;
        let op = maker.op(
            "bo",
            k as u64,
            OpBody::free_guide(vec![Vec3::new(x, 8.4, 0.6), Vec3::new(x, 8.0, 0.8)]),
        );
        s.good.submit(&[op]).expect("submit");
        if k == BURST / 2 {
            send(
                &mut ws,
                Ws::Binary(Message::Changes(vec![change.clone()]).encode().into()),
            )
            .await;
        }
    }
    let (msgs, closed) = until_close(&mut ws).await;
    let error = msgs.iter().find_map(|m| match m {
        Message::Error { message, .. } => Some(message.clone()),
        _ => None,
    });
    assert!(
        error
            .as_deref()
            .is_some_and(|e| e.contains("no earlier op created")),
        "{error:?}"
    );
    assert_eq!(closed.map(|c| c.0), Some(close::REFUSED));
    s.good
        .wait_caught_up(Duration::from_secs(20))
        .await
        .expect("the whole burst is acknowledged");
    assert_eq!(stored_len(&s).await, before + BURST);
    let ops = stored_ops(&s.db, &s.session).await.expect("ops");
    assert!(ops.iter().all(|o| o.author != "ana"));
    hairbrush_tests::collab::fold_hash(&ops).expect("the stored log folds");
    good_client_still_served(&s, 1000).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_revoked_and_foreign_tokens_are_refused_before_the_upgrade() {
    let cfg = RelayConfig {
        token_recheck: Duration::from_millis(200),
        ..RelayConfig::default()
    };
    let s = setup("bad-tokens", cfg).await;
    // Connected before the revocation below: closed once the token is checked again.
    let mut live = raw(&s.url, Some(&s.tokens[0])).await.expect("connects");
    let (status, body) = raw(&s.url, Some("hb_not_a_token"))
        .await
        .map(|_| ())
        .expect_err("refused");
    assert_eq!(status, 401);
    assert!(body.contains("invalid or revoked token"), "{body}");
    let (status, body) = raw(&s.url, None).await.map(|_| ()).expect_err("refused");
    assert_eq!(status, 401);
    assert!(body.contains("no token"), "{body}");
    let other = s.url.replace(&s.session, "someothersession");
    let (status, body) = raw(&other, Some(&s.tokens[0]))
        .await
        .map(|_| ())
        .expect_err("refused");
    assert_eq!(status, 403);
    assert!(body.contains("not someothersession"), "{body}");
    let bad_path = s.url.replace(&s.session, "a/b");
    let (status, _) = raw(&bad_path, Some(&s.tokens[0]))
        .await
        .map(|_| ())
        .expect_err("refused");
    assert_eq!(status, 404);
    // Revoked: refused from then on.
    let store = Store::open(&s.db).await.expect("store");
    store.revoke_token(&s.tokens[0]).await.expect("revoke");
    let (_, closed) = until_close(&mut live).await;
    let (code, reason) = closed.expect("the live connection is closed");
    assert_eq!(code, close::REVOKED, "{reason}");
    assert!(reason.contains("revoked"), "{reason}");
    let (status, _) = raw(&s.url, Some(&s.tokens[0]))
        .await
        .map(|_| ())
        .expect_err("refused");
    assert_eq!(status, 401);
    // The client library reports it and stops.
    let c = client(&s.url, &s.tokens[0], ActorId::for_name("ana-device")).expect("client");
    let err = c
        .wait_caught_up(Duration::from_secs(10))
        .await
        .map(|_| ())
        .expect_err("refused");
    assert!(err.contains("401"), "{err}");
    good_client_still_served(&s, 3).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn viewers_receive_everything_but_their_changes_are_refused() {
    let s = setup("viewer", RelayConfig::default()).await;
    good_client_still_served(&s, 4).await;
    let viewer = client(&s.url, &s.tokens[2], ActorId::for_name("sup-device")).expect("client");
    viewer
        .wait_caught_up(Duration::from_secs(10))
        .await
        .expect("viewer catches up");
    assert_eq!(
        viewer.state().doc.ops().len(),
        3,
        "the viewer sees the session"
    );
    let op = OpMaker::new(ActorId::for_name("sup-device")).op(
        "sup",
        0,
        OpBody::free_guide(vec![Vec3::new(0.1, 8.4, 0.6), Vec3::new(0.15, 8.0, 0.8)]),
    );
    let err = viewer
        .submit(std::slice::from_ref(&op))
        .map(|_| ())
        .expect_err("refused locally");
    assert!(err.contains("viewer"), "{err}");
    // Sent anyway, bypassing the library: refused by the server.
    let mut doc = replica(&s, ActorId::for_name("sup-device")).await;
    let change = doc.append(&[op]).expect("change");
    let (error, code, reason) = refusal(&s, 2, change).await;
    assert_eq!(code, close::FORBIDDEN, "{reason}");
    assert!(error.contains("viewers cannot change"), "{error}");
    assert_eq!(stored_len(&s).await, 3);
    good_client_still_served(&s, 5).await;
    assert_eq!(stored_len(&s).await, 4);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flooding_client_is_cut_off_while_others_keep_working() {
    let cfg = RelayConfig {
        rate_messages: 100.0,
        burst_messages: 200.0,
        ..RelayConfig::default()
    };
    let s = setup("flood", cfg).await;
    // Flood: pings as fast as the socket takes them.
    let mut flood = raw(&s.url, Some(&s.tokens[0])).await.expect("connects");
    for n in 0..5000u64 {
        if flood
            .feed(Ws::Binary(Message::Ping(n).encode().into()))
            .await
            .is_err()
        {
            break;
        }
    }
    let _ = flood.flush().await;
    let (_, closed) = until_close(&mut flood).await;
    let (code, reason) = closed.expect("the flood is closed");
    assert_eq!(code, close::RATE_LIMITED, "{reason}");
    assert!(reason.contains("rate limit"), "{reason}");
    assert_eq!(stored_len(&s).await, 2);
    good_client_still_served(&s, 1).await;
}

/// A sink that never accepts anything: a peer whose socket stopped draining.
struct Stuck;

impl futures_util::Sink<WireOut> for Stuck {
    type Error = ();
    fn poll_ready(
        self: std::pin::Pin<&mut Self>,
        _: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Result<(), ()>> {
        std::task::Poll::Pending
    }
    fn start_send(self: std::pin::Pin<&mut Self>, _: WireOut) -> Result<(), ()> {
        Ok(())
    }
    fn poll_flush(
        self: std::pin::Pin<&mut Self>,
        _: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Result<(), ()>> {
        std::task::Poll::Pending
    }
    fn poll_close(
        self: std::pin::Pin<&mut Self>,
        _: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Result<(), ()>> {
        std::task::Poll::Pending
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_peer_that_stops_draining_is_dropped_without_holding_up_the_room() {
    // The relay's connection logic over a plain stream and sink (no sockets) for the stuck peer, and
    // over TCP for a working client of the same room.
    let dir = temp_dir("stuck").expect("temp dir");
    let db = dir.join("relay.sqlite");
    let (session, tokens) = create_session(&db, &[("ana", Role::Editor), ("bo", Role::Editor)])
        .await
        .expect("session");
    let store = Store::open(&db).await.expect("store");
    let cfg = RelayConfig {
        send_queue: 8,
        ..RelayConfig::default()
    };
    let relay = Relay::new(SqliteLog(store), cfg, None);
    let url = serve_on_loopback(&relay, &session).await.expect("serve");
    let grant = Grant {
        session: session.clone(),
        user: "ana".into(),
        role: GrantRole::Editor,
    };
    let stuck = relay.clone();
    let peer = tokio::spawn(async move {
        stuck
            .connection(
                grant,
                Box::pin(futures_util::stream::pending()),
                Box::pin(Stuck),
            )
            .await;
    });
    let good = client(&url, &tokens[1], ActorId::for_name("bo-device")).expect("client");
    good.wait_caught_up(Duration::from_secs(10))
        .await
        .expect("joins");
    for k in 0..40u64 {
        let ops = good.state().doc.ops().to_vec();
        let op = OpMaker::resume(ActorId::for_name("bo-device"), &ops).op(
            "bo",
            k,
            OpBody::free_guide(vec![Vec3::new(0.1, 8.4, 0.6), Vec3::new(0.15, 8.0, 0.8)]),
        );
        good.submit(&[op]).expect("submit");
        good.wait_caught_up(Duration::from_secs(10))
            .await
            .expect("acknowledged while a peer is stuck");
    }
    assert_eq!(
        relay
            .stats()
            .slow_peers
            .load(std::sync::atomic::Ordering::Relaxed),
        1,
        "the stuck peer was dropped"
    );
    assert_eq!(stored_ops(&db, &session).await.expect("ops").len(), 2 + 40);
    peer.abort();
}

//! The client library: a replica of one session kept in sync with a relay, reconnecting by itself.
//!
//! [`Client::connect`] starts a background task that owns the WebSocket. On every (re)connection it
//! first resends the changes the server has not acknowledged (in order), then catches up through the
//! automerge sync protocol; afterwards changes flow as they are made. Local edits
//! ([`Client::submit`]) go into the local document at once and are sent; they stay pending until the
//! server acknowledges them, so a dropped connection or a restarted server loses nothing.
//!
//! The desktop editor and the VR mode use it through [`Client::state`] (the document and its ops)
//! and an optional observer called for every [`ClientEvent`].

use crate::protocol::{Message, Presence, close};
use crate::{SessionDoc, SyncPeer, parse_changes};
use bytes::Bytes;
use futures_util::{FutureExt, SinkExt, StreamExt};
use hairbrush_core::session::{ActorId, Op, OpId};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use tokio::net::TcpStream;
use tokio::sync::mpsc;
use tokio_tungstenite::tungstenite::Message as WsMessage;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::http::HeaderValue;

/// How the client connects.
#[derive(Clone, Debug)]
pub struct ClientConfig {
    /// `ws://HOST:PORT/SESSION_ID`.
    pub url: String,
    /// The token (`hairbrush token issue`).
    pub token: String,
    /// This replica's automerge actor (one per device or process: two live clients must not share
    /// one).
    pub actor: ActorId,
    /// Reconnect after a lost connection.
    pub reconnect: bool,
    /// Keep a full replica: apply what others send and catch up on (re)connecting. `false` makes a
    /// send-only client (load generators): it sends real changes, receives every forwarded message
    /// and counts it, but its document holds only its own changes.
    pub apply_remote: bool,
    /// Give up when no connection succeeded for this long.
    pub reconnect_timeout: Duration,
    /// Keep-alive interval.
    pub ping_every: Duration,
    /// A connection with nothing received for this long is dropped and retried.
    pub read_timeout: Duration,
    /// Seed of the reconnect backoff jitter.
    pub seed: u64,
}

impl ClientConfig {
    /// Defaults for a URL, token and actor.
    pub fn new(url: impl Into<String>, token: impl Into<String>, actor: ActorId) -> Self {
        Self {
            url: url.into(),
            token: token.into(),
            actor,
            reconnect: true,
            apply_remote: true,
            reconnect_timeout: Duration::from_secs(30),
            ping_every: Duration::from_secs(10),
            read_timeout: Duration::from_secs(35),
            seed: u64::from_le_bytes(actor.0[..8].try_into().unwrap_or_default()),
        }
    }
}

/// What the client observed.
#[derive(Debug)]
pub enum ClientEvent<'a> {
    /// Connected (the server's welcome arrived).
    Connected {
        /// 0 for the first connection.
        reconnects: u64,
    },
    /// Caught up with the server after (re)connecting.
    CaughtUp,
    /// Ops of others arrived (ids as inserted).
    Received(&'a [OpId]),
    /// The server made these of our changes durable.
    Acked(usize),
    /// Another user's presence.
    Presence {
        /// Who.
        user: &'a str,
        /// Their connection.
        peer: u64,
        /// What.
        presence: &'a Presence,
    },
    /// Another user left.
    PeerLeft {
        /// Who.
        user: &'a str,
        /// Their connection.
        peer: u64,
    },
    /// The server refused something.
    Refused {
        /// Close code kind.
        code: u16,
        /// Why.
        message: &'a str,
    },
    /// The connection was lost or closed.
    Disconnected(&'a str),
}

/// Whether this client may send changes.
fn writable(st: &ClientState) -> Result<(), String> {
    if let Some(f) = &st.fatal {
        return Err(format!("the client stopped: {f}"));
    }
    if st.role.as_deref() == Some("viewer") {
        return Err("this token is a viewer's: viewers cannot change the session".into());
    }
    Ok(())
}

/// Keeps a change pending until acknowledged and sends it now if connected.
fn queue(st: &mut ClientState, change: Prepared) -> [u8; 32] {
    let Prepared { hash, bytes, ops } = change;
    st.pending.push((hash, bytes.clone(), ops));
    if let Some(out) = &st.out {
        let _ = out.send(WsMessage::Binary(Bytes::from(
            Message::Changes(vec![bytes]).encode(),
        )));
    }
    hash
}

/// A change made by [`Client::prepare`], not sent yet.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// Its hash.
    pub hash: [u8; 32],
    /// Its bytes.
    pub bytes: Vec<u8>,
    /// The ops it carries.
    pub ops: Vec<OpId>,
}

/// Called from the client's task for each event; keep it short.
pub type Observer = Arc<dyn Fn(&ClientEvent<'_>) + Send + Sync>;

/// The replica and its bookkeeping.
#[derive(Debug)]
pub struct ClientState {
    /// The session document.
    pub doc: SessionDoc,
    /// Changes sent but not acknowledged, in order: (hash, bytes, ops).
    pub pending: Vec<([u8; 32], Vec<u8>, Vec<OpId>)>,
    /// User name (from the server's welcome).
    pub user: Option<String>,
    /// Role (from the welcome).
    pub role: Option<String>,
    /// Connected now.
    pub connected: bool,
    /// Caught up since the current connection began.
    pub caught_up: bool,
    /// Successful connections after the first.
    pub reconnects: u64,
    /// Why the client stopped for good, if it did.
    pub fatal: Option<String>,
    /// The last refusal or error the server sent.
    pub last_error: Option<String>,
    /// When something last arrived from the server (ops, acks).
    pub last_activity: Instant,
    /// Ops acknowledged so far.
    pub acked_ops: Vec<OpId>,
    /// Changes of others received live.
    pub received_changes: u64,
    out: Option<mpsc::UnboundedSender<WsMessage>>,
}

struct Shared {
    state: Mutex<ClientState>,
    /// Whether remote changes are applied ([`ClientConfig::apply_remote`]).
    apply_remote: bool,
    observer: Option<Observer>,
    stop: tokio::sync::watch::Sender<bool>,
    kill: tokio::sync::Notify,
}

/// A connected (or reconnecting) replica.
#[derive(Clone)]
pub struct Client {
    shared: Arc<Shared>,
    task: Arc<Mutex<Option<tokio::task::JoinHandle<()>>>>,
}

/// Why a connection attempt failed.
#[derive(Debug)]
enum Failure {
    /// Do not retry (refused token, refused change, viewer write).
    Fatal(String),
    /// Retry.
    Transient(String),
}

impl Client {
    /// Starts the client for the session at `cfg.url` (an empty replica: it catches up from the
    /// server).
    pub fn connect(cfg: ClientConfig, observer: Option<Observer>) -> crate::Result<Self> {
        let session = cfg.url.rsplit('/').next().unwrap_or_default().to_string();
        let doc = SessionDoc::new(&session, cfg.actor)?;
        let (stop, _) = tokio::sync::watch::channel(false);
        let shared = Arc::new(Shared {
            apply_remote: cfg.apply_remote,
            state: Mutex::new(ClientState {
                doc,
                pending: Vec::new(),
                user: None,
                role: None,
                connected: false,
                caught_up: false,
                reconnects: 0,
                fatal: None,
                last_error: None,
                last_activity: Instant::now(),
                acked_ops: Vec::new(),
                received_changes: 0,
                out: None,
            }),
            observer,
            stop,
            kill: tokio::sync::Notify::new(),
        });
        let task = tokio::spawn(run(shared.clone(), cfg));
        Ok(Self {
            shared,
            task: Arc::new(Mutex::new(Some(task))),
        })
    }

    /// The replica (lock briefly: the client's task needs it to apply what arrives).
    pub fn state(&self) -> MutexGuard<'_, ClientState> {
        lock(&self.shared)
    }

    /// Appends ops to the local document as one change and sends it (or queues it until the
    /// connection is back). Returns the change hash.
    pub fn submit(&self, ops: &[Op]) -> Result<[u8; 32], String> {
        let mut st = lock(&self.shared);
        writable(&st)?;
        let (hash, bytes) = st.doc.append_change(ops).map_err(|e| e.to_string())?;
        Ok(queue(
            &mut st,
            Prepared {
                hash: hash.0,
                bytes,
                ops: ops.iter().map(|o| o.id).collect(),
            },
        ))
    }

    /// For a send-only client (`apply_remote: false`, whose document changes only by its own
    /// hand): appends ops to the local document as one change now, to be sent later with
    /// [`Client::send_prepared`], in the order prepared. A client that does the editor's work
    /// ahead (a load generator, an offline import) keeps it out of the moment of sending.
    pub fn prepare(&self, ops: &[Op]) -> Result<Prepared, String> {
        if self.shared.apply_remote {
            return Err(
                "only a send-only client prepares changes: a full replica syncs its whole \
                 document, prepared changes included"
                    .into(),
            );
        }
        let mut st = lock(&self.shared);
        let (hash, bytes) = st.doc.append_change(ops).map_err(|e| e.to_string())?;
        Ok(Prepared {
            hash: hash.0,
            bytes,
            ops: ops.iter().map(|o| o.id).collect(),
        })
    }

    /// Sends a change made by [`Client::prepare`] (or queues it until the connection is back).
    pub fn send_prepared(&self, prepared: Prepared) -> Result<[u8; 32], String> {
        let mut st = lock(&self.shared);
        writable(&st)?;
        Ok(queue(&mut st, prepared))
    }

    /// Sends a raw message (tests of the server's refusals use it).
    pub fn send_raw(&self, message: &Message) -> bool {
        let st = lock(&self.shared);
        st.out.as_ref().is_some_and(|out| {
            out.send(WsMessage::Binary(Bytes::from(message.encode())))
                .is_ok()
        })
    }

    /// Sends this user's presence (dropped while disconnected: presence is ephemeral).
    pub fn send_presence(&self, presence: Presence) -> Result<(), String> {
        presence.validate()?;
        self.send_raw(&Message::Presence(presence));
        Ok(())
    }

    /// Waits until caught up with no pending changes, or the client stopped, or `timeout`.
    pub async fn wait_caught_up(&self, timeout: Duration) -> Result<(), String> {
        let start = Instant::now();
        loop {
            {
                let st = lock(&self.shared);
                if let Some(f) = &st.fatal {
                    return Err(f.clone());
                }
                if st.connected && st.caught_up && st.pending.is_empty() {
                    return Ok(());
                }
            }
            if start.elapsed() > timeout {
                return Err(format!(
                    "not caught up with the server after {} s",
                    timeout.as_secs_f64()
                ));
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }

    /// Waits until caught up, nothing pending, and nothing arrived for `settle`.
    pub async fn wait_quiet(&self, settle: Duration, timeout: Duration) -> Result<(), String> {
        let start = Instant::now();
        loop {
            self.wait_caught_up(timeout.saturating_sub(start.elapsed()))
                .await?;
            let quiet = lock(&self.shared).last_activity.elapsed();
            if quiet >= settle {
                return Ok(());
            }
            if start.elapsed() > timeout {
                return Err("the session did not settle".into());
            }
            tokio::time::sleep((settle - quiet).min(Duration::from_millis(50))).await;
        }
    }

    /// Closes the connection and stops reconnecting.
    pub async fn close(&self) {
        let _ = self.shared.stop.send(true);
        {
            let st = lock(&self.shared);
            if let Some(out) = &st.out {
                let _ = out.send(WsMessage::Close(None));
            }
        }
        let task = self.task.lock().ok().and_then(|mut t| t.take());
        if let Some(task) = task {
            let _ = tokio::time::timeout(Duration::from_secs(5), task).await;
        }
    }

    /// Drops the connection abruptly (no close frame), as a network failure would; the client then
    /// reconnects. For tests.
    pub fn drop_connection(&self) {
        lock(&self.shared).out = None;
        self.shared.kill.notify_one();
    }
}

fn lock(shared: &Shared) -> MutexGuard<'_, ClientState> {
    match shared.state.lock() {
        Ok(g) => g,
        Err(p) => p.into_inner(),
    }
}

fn emit(shared: &Shared, event: ClientEvent<'_>) {
    if let Some(o) = &shared.observer {
        o(&event);
    }
}

async fn run(shared: Arc<Shared>, cfg: ClientConfig) {
    let mut stop = shared.stop.subscribe();
    let mut last_ok = Instant::now();
    let mut attempt: u32 = 0;
    let mut rng = cfg.seed | 1;
    loop {
        let result = tokio::select! {
            r = connect_once(&shared, &cfg, &mut last_ok) => r,
            _ = stop.wait_for(|s| *s) => return,
        };
        {
            let mut st = lock(&shared);
            st.connected = false;
            st.caught_up = false;
            st.out = None;
        }
        let why = match result {
            Ok(()) => "closed".to_string(),
            Err(Failure::Fatal(why)) => {
                lock(&shared).fatal = Some(why.clone());
                emit(&shared, ClientEvent::Disconnected(&why));
                return;
            }
            Err(Failure::Transient(why)) => why,
        };
        emit(&shared, ClientEvent::Disconnected(&why));
        if !cfg.reconnect || *stop.borrow() {
            lock(&shared).fatal = Some(format!("disconnected: {why}"));
            return;
        }
        if last_ok.elapsed() > cfg.reconnect_timeout {
            lock(&shared).fatal = Some(format!(
                "no connection for {} s (last: {why})",
                cfg.reconnect_timeout.as_secs()
            ));
            return;
        }
        // Exponential backoff from 20 ms to 2 s, with jitter so that a restarted server is not hit
        // by every client at once.
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        let base = 20u64 << attempt.min(7);
        let wait = base.min(2000) / 2 + rng % (base.min(2000) / 2 + 1);
        attempt += 1;
        tokio::select! {
            _ = tokio::time::sleep(Duration::from_millis(wait)) => {}
            _ = stop.wait_for(|s| *s) => return,
        }
    }
}

async fn connect_once(
    shared: &Arc<Shared>,
    cfg: &ClientConfig,
    last_ok: &mut Instant,
) -> Result<(), Failure> {
    let mut request = cfg
        .url
        .as_str()
        .into_client_request()
        .map_err(|e| Failure::Fatal(format!("bad url {}: {e}", cfg.url)))?;
    let auth = HeaderValue::from_str(&format!("Bearer {}", cfg.token))
        .map_err(|_| Failure::Fatal("the token has characters a header cannot carry".into()))?;
    request.headers_mut().insert("authorization", auth);
    let host = request
        .uri()
        .authority()
        .map(|a| a.as_str().to_string())
        .ok_or_else(|| Failure::Fatal(format!("no host in {}", cfg.url)))?;
    let tcp = tokio::time::timeout(Duration::from_secs(5), TcpStream::connect(&host))
        .await
        .map_err(|_| Failure::Transient(format!("connecting to {host} timed out")))?
        .map_err(|e| Failure::Transient(format!("connecting to {host}: {e}")))?;
    let _ = tcp.set_nodelay(true);
    let ws_cfg = crate::protocol::ws_config();
    let (ws, _) = match tokio::time::timeout(
        Duration::from_secs(10),
        tokio_tungstenite::client_async_with_config(request, tcp, Some(ws_cfg)),
    )
    .await
    {
        Err(_) => return Err(Failure::Transient("handshake timed out".into())),
        Ok(Err(tokio_tungstenite::tungstenite::Error::Http(response))) => {
            let status = response.status();
            let body = response
                .body()
                .as_ref()
                .map(|b| String::from_utf8_lossy(b).trim().to_string())
                .unwrap_or_default();
            let why = format!("the server refused the connection: {status}: {body}");
            return Err(if status.is_client_error() {
                Failure::Fatal(why)
            } else {
                Failure::Transient(why)
            });
        }
        Ok(Err(e)) => return Err(Failure::Transient(format!("handshake: {e}"))),
        Ok(Ok(ws)) => ws,
    };
    let (mut sink, mut stream) = ws.split();
    let (out, mut out_rx) = mpsc::unbounded_channel::<WsMessage>();
    let ping_every = cfg.ping_every;
    let writer = tokio::spawn(async move {
        let mut nonce = 0u64;
        loop {
            tokio::select! {
                m = out_rx.recv() => match m {
                    Some(m) => {
                        let mut is_close = matches!(m, WsMessage::Close(_));
                        let mut ok = sink.feed(m).await.is_ok();
                        while ok && !is_close {
                            match out_rx.try_recv() {
                                Ok(m) => {
                                    is_close = matches!(m, WsMessage::Close(_));
                                    ok = sink.feed(m).await.is_ok();
                                }
                                Err(_) => break,
                            }
                        }
                        if !ok || sink.flush().await.is_err() || is_close { break; }
                    }
                    None => break,
                },
                _ = tokio::time::sleep(ping_every) => {
                    nonce += 1;
                    let ping = WsMessage::Binary(Bytes::from(Message::Ping(nonce).encode()));
                    if sink.send(ping).await.is_err() { break; }
                }
            }
        }
        let _ = sink.close().await;
    });
    let result = session_loop(shared, cfg, &out, &mut stream, last_ok).await;
    drop(out);
    writer.abort();
    result
}

/// How many `Changes` messages that were already received a replica applies in one call at most.
const MAX_GATHERED_MESSAGES: usize = 64;

async fn session_loop<S>(
    shared: &Arc<Shared>,
    cfg: &ClientConfig,
    out: &mpsc::UnboundedSender<WsMessage>,
    stream: &mut S,
    last_ok: &mut Instant,
) -> Result<(), Failure>
where
    S: futures_util::Stream<Item = Result<WsMessage, tokio_tungstenite::tungstenite::Error>>
        + Unpin,
{
    let send = |m: Message| {
        let _ = out.send(WsMessage::Binary(Bytes::from(m.encode())));
    };
    let mut peer = SyncPeer::new();
    let mut server_done = false;
    // A message read while gathering changes that were already received (handled next).
    let mut stashed: Option<Option<Result<WsMessage, _>>> = None;
    loop {
        let next = match stashed.take() {
            Some(n) => Ok(n),
            None => tokio::select! {
                n = tokio::time::timeout(cfg.read_timeout, stream.next()) => n,
                _ = shared.kill.notified() => {
                    return Err(Failure::Transient("connection dropped".into()));
                }
            },
        };
        let next = match next {
            Err(_) => {
                return Err(Failure::Transient(format!(
                    "nothing from the server for {} s",
                    cfg.read_timeout.as_secs()
                )));
            }
            Ok(None) => return Err(Failure::Transient("connection closed".into())),
            Ok(Some(Err(e))) => return Err(Failure::Transient(format!("connection: {e}"))),
            Ok(Some(Ok(m))) => m,
        };
        let bytes = match next {
            WsMessage::Binary(b) => b,
            WsMessage::Close(frame) => {
                let (code, reason) = frame
                    .map(|f| (u16::from(f.code), f.reason.to_string()))
                    .unwrap_or((1005, String::new()));
                let why = format!("the server closed the connection ({code}): {reason}");
                let fatal = matches!(
                    code,
                    close::FORBIDDEN
                        | close::REFUSED
                        | close::INVALID_MESSAGE
                        | close::REVOKED
                        | 1003
                );
                return Err(if fatal {
                    Failure::Fatal(why)
                } else {
                    Failure::Transient(why)
                });
            }
            _ => continue,
        };
        let msg = Message::decode(&bytes)
            .map_err(|e| Failure::Fatal(format!("the server sent an invalid message: {e}")))?;
        let mut st = lock(shared);
        match msg {
            Message::Welcome { user, role, .. } => {
                st.user = Some(user);
                st.role = Some(role);
                st.connected = true;
                st.last_activity = Instant::now();
                *last_ok = Instant::now();
                // Resend what was never acknowledged, in order, then start catching up.
                let pending: Vec<Vec<u8>> = st.pending.iter().map(|p| p.1.clone()).collect();
                for chunk in pending.chunks(256) {
                    send(Message::Changes(chunk.to_vec()));
                }
                if !cfg.apply_remote {
                    server_done = true;
                } else if let Some(m) = peer.generate(&mut st.doc) {
                    send(Message::Sync(m));
                }
                st.out = Some(out.clone());
                let reconnects = st.reconnects;
                st.reconnects += 1;
                drop(st);
                emit(shared, ClientEvent::Connected { reconnects });
                if !server_done {
                    continue;
                }
                // A send-only client has nothing to catch up: done now, not when the next
                // message happens to arrive (in a quiet room, none may).
            }
            Message::Sync(m) => {
                let n = peer
                    .receive(&mut st.doc, &m)
                    .map_err(|e| Failure::Fatal(format!("catching up: {e}")))?;
                if n > 0 {
                    st.last_activity = Instant::now();
                }
                if !st.caught_up && !peer.have_their_heads(&mut st.doc) {
                    if let Some(reply) = peer.generate(&mut st.doc) {
                        send(Message::Sync(reply));
                    }
                } else {
                    server_done = true;
                }
                let ids = st.doc.last_inserted().to_vec();
                drop(st);
                if !ids.is_empty() {
                    emit(shared, ClientEvent::Received(&ids));
                }
            }
            Message::SyncDone => {
                server_done = true;
                drop(st);
            }
            Message::Changes(list) if !cfg.apply_remote => {
                st.received_changes += list.len() as u64;
                drop(st);
            }
            Message::Changes(list) => {
                st.received_changes += list.len() as u64;
                // These and the changes already received after them, in one call: automerge's
                // cost per call dominates, and a replica that fell behind catches up faster.
                let mut changes = Vec::with_capacity(list.len());
                let mut lists = vec![list];
                while stashed.is_none() && lists.len() < MAX_GATHERED_MESSAGES {
                    match stream.next().now_or_never() {
                        None => break,
                        Some(Some(Ok(WsMessage::Binary(b)))) => match Message::decode(&b) {
                            Ok(Message::Changes(more)) => {
                                st.received_changes += more.len() as u64;
                                lists.push(more);
                            }
                            _ => stashed = Some(Some(Ok(WsMessage::Binary(b)))),
                        },
                        Some(other) => stashed = Some(other),
                    }
                }
                for bytes in lists.iter().flatten() {
                    changes.extend(parse_changes(bytes).map_err(|e| {
                        Failure::Fatal(format!("the server sent a bad change: {e}"))
                    })?);
                }
                st.doc
                    .apply_parsed(changes)
                    .map_err(|e| Failure::Fatal(format!("applying a change: {e}")))?;
                let ids = st.doc.last_inserted().to_vec();
                st.last_activity = Instant::now();
                drop(st);
                if !ids.is_empty() {
                    emit(shared, ClientEvent::Received(&ids));
                }
            }
            Message::Ack(hashes) => {
                let mut n = 0;
                for h in hashes {
                    if let Some(k) = st.pending.iter().position(|p| p.0 == h) {
                        let (_, _, ids) = st.pending.remove(k);
                        st.acked_ops.extend(ids);
                        n += 1;
                    }
                }
                st.last_activity = Instant::now();
                drop(st);
                emit(shared, ClientEvent::Acked(n));
            }
            Message::PeerPresence {
                user,
                peer: p,
                presence,
            } => {
                drop(st);
                emit(
                    shared,
                    ClientEvent::Presence {
                        user: &user,
                        peer: p,
                        presence: &presence,
                    },
                );
            }
            Message::PeerLeft { user, peer: p } => {
                drop(st);
                emit(
                    shared,
                    ClientEvent::PeerLeft {
                        user: &user,
                        peer: p,
                    },
                );
            }
            Message::Error { code, message } => {
                st.last_error = Some(message.clone());
                drop(st);
                emit(
                    shared,
                    ClientEvent::Refused {
                        code,
                        message: &message,
                    },
                );
            }
            Message::Ping(n) => {
                drop(st);
                send(Message::Pong(n));
            }
            Message::Pong(_) => drop(st),
            Message::Presence(_) => {
                drop(st);
                return Err(Failure::Fatal(
                    "the server sent a client-only message".into(),
                ));
            }
        }
        if server_done {
            let mut st = lock(shared);
            if !st.caught_up && st.pending.is_empty() {
                st.caught_up = true;
                drop(st);
                emit(shared, ClientEvent::CaughtUp);
            }
        }
    }
}

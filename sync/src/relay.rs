//! The relay server: one room per session at `ws://HOST:PORT/SESSION_ID`.
//!
//! - **Auth** happens before the WebSocket upgrade: the HTTP request is read (peeked) from the
//!   socket, its token (`Authorization: Bearer T`, or `?token=T`) checked against storage, and a
//!   bad, revoked or foreign token answered with HTTP 401/403 and a reason; no WebSocket is opened.
//! - **Rooms** are actors (one task per loaded session) owning the session document. A change from
//!   a peer is checked ([`Room::check_change`]: parse, dependencies, actor bound to that user, seq,
//!   only inserts of valid ops into the op list, the fold's reference rules, the app's admission
//!   check), applied in memory (all the changes of a room's batch in one call; the reference rules
//!   are checked on the result), stored durably through the group-commit writer, and only then
//!   acknowledged to its sender and forwarded to the others (one frame per peer per batch).
//!   Sync-protocol replies are generated after the batch is durable, so nothing that is not durable
//!   ever leaves the server. A refused change is never stored; if it already touched the in-memory
//!   document, the room reloads from storage and retries the batch's other messages one by one.
//! - **Limits**: message and frame sizes, a bounded send queue per peer (a peer that does not keep
//!   up is closed with [`close::TOO_SLOW`] and catches up when it reconnects), a token-bucket rate
//!   limit per connection, an idle timeout, close codes with reasons.
//! - **Presence** is relayed to the others of the room, rate-limited, never stored.
//!
//! The connection logic ([`Relay::connection`]) is generic over a stream and sink of [`WireIn`] /
//! [`WireOut`], so it runs over tungstenite or over plain channels in tests.

use crate::persist::{Grant, LoadedSession, LogStore, Role, load_session, snapshot_in_background};
use crate::protocol::{MAX_FRAME_BYTES, MAX_MESSAGE_BYTES, Message, Presence, close};
use crate::{ListInsert, SessionDoc, SyncPeer, list_inserts, parse_changes};
use automerge::ChangeHash;
use automerge::legacy::OpType;
use futures_util::{Sink, SinkExt, Stream, StreamExt};
use hairbrush_core::session::{ActorId, Op, OpBody, OpId, admit};
use std::collections::{BTreeMap, BTreeSet, HashMap, HashSet};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::io::AsyncWriteExt;
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{mpsc, oneshot, watch};
use tokio_tungstenite::tungstenite::Message as WsMessage;
use tokio_tungstenite::tungstenite::protocol::frame::CloseFrame;
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;

pub use bytes::Bytes;

/// The relay's limits and timings.
#[derive(Clone, Debug)]
pub struct RelayConfig {
    /// Largest WebSocket message accepted.
    pub max_message_bytes: usize,
    /// Largest WebSocket frame accepted.
    pub max_frame_bytes: usize,
    /// Messages queued for one peer before it is dropped as too slow.
    pub send_queue: usize,
    /// Sustained messages per second one connection may send.
    pub rate_messages: f64,
    /// Burst of messages above the rate.
    pub burst_messages: f64,
    /// Sustained bytes per second one connection may send.
    pub rate_bytes: f64,
    /// Burst of bytes above the rate.
    pub burst_bytes: f64,
    /// Presence updates per second relayed per peer (more are dropped silently).
    pub presence_per_s: f64,
    /// A connection silent this long is closed.
    pub idle_timeout: Duration,
    /// How often a live connection's token is checked again (a revoked token closes it).
    pub token_recheck: Duration,
    /// The HTTP request must arrive within this.
    pub handshake_timeout: Duration,
    /// A room with no peers is unloaded after this.
    pub room_idle: Duration,
    /// Most changes in one `Changes` message.
    pub max_changes_per_message: usize,
}

impl Default for RelayConfig {
    fn default() -> Self {
        Self {
            max_message_bytes: MAX_MESSAGE_BYTES,
            max_frame_bytes: MAX_FRAME_BYTES,
            send_queue: 1024,
            rate_messages: 200.0,
            burst_messages: 400.0,
            rate_bytes: 4.0 * 1024.0 * 1024.0,
            burst_bytes: 32.0 * 1024.0 * 1024.0,
            presence_per_s: 60.0,
            idle_timeout: Duration::from_secs(60),
            token_recheck: Duration::from_secs(10),
            handshake_timeout: Duration::from_secs(10),
            room_idle: Duration::from_secs(30),
            max_changes_per_message: 1024,
        }
    }
}

/// An extra check of each op before it is admitted (the app uses it to refuse strokes the brush
/// cannot build); `Err` holds the reason.
pub type Admission = Arc<dyn Fn(&Op) -> Result<(), String> + Send + Sync>;

/// Counters of what the relay did.
#[derive(Debug, Default)]
pub struct RelayStats {
    /// WebSocket connections accepted.
    pub connections: AtomicU64,
    /// Handshakes refused (bad token, bad path).
    pub refused_handshakes: AtomicU64,
    /// Changes stored.
    pub changes_stored: AtomicU64,
    /// Changes refused.
    pub changes_refused: AtomicU64,
    /// Peers dropped for not keeping up.
    pub slow_peers: AtomicU64,
    /// Room reloads after a refused change touched the in-memory document.
    pub room_reloads: AtomicU64,
    /// How long a `Changes` message stayed in the relay: from its frame's decoding until its
    /// changes were durable and forwarded (or refused).
    pub residence: Histogram,
    /// How long each durable group commit took (the store's `append_batch`).
    pub commit: Histogram,
    /// How long a room waited for its write: queued behind other commits, then its own.
    pub write_wait: Histogram,
}

/// Upper edges of [`Histogram`]'s buckets, in microseconds (the last bucket is open).
pub const HISTOGRAM_EDGES_US: [u64; 11] = [
    100, 200, 500, 1_000, 2_000, 5_000, 10_000, 20_000, 50_000, 100_000, 200_000,
];

/// A lock-free histogram of durations: counts per bucket of [`HISTOGRAM_EDGES_US`], the sum and
/// the maximum. For operators (`hairbrush serve --stats-every`), and for finding where a latency
/// tail comes from.
#[derive(Debug, Default)]
pub struct Histogram {
    counts: [AtomicU64; HISTOGRAM_EDGES_US.len() + 1],
    sum_us: AtomicU64,
    max_us: AtomicU64,
}

impl Histogram {
    /// Counts one duration.
    pub fn record(&self, d: Duration) {
        let us = u64::try_from(d.as_micros()).unwrap_or(u64::MAX);
        let k = HISTOGRAM_EDGES_US
            .iter()
            .position(|&e| us <= e)
            .unwrap_or(HISTOGRAM_EDGES_US.len());
        self.counts[k].fetch_add(1, Ordering::Relaxed);
        self.sum_us.fetch_add(us, Ordering::Relaxed);
        self.max_us.fetch_max(us, Ordering::Relaxed);
    }

    /// The counts per bucket (the last one: over the last edge).
    pub fn counts(&self) -> [u64; HISTOGRAM_EDGES_US.len() + 1] {
        std::array::from_fn(|k| self.counts[k].load(Ordering::Relaxed))
    }

    /// How many durations were counted.
    pub fn n(&self) -> u64 {
        self.counts().iter().sum()
    }

    /// Their sum, in microseconds.
    pub fn sum_us(&self) -> u64 {
        self.sum_us.load(Ordering::Relaxed)
    }

    /// The longest, in microseconds.
    pub fn max_us(&self) -> u64 {
        self.max_us.load(Ordering::Relaxed)
    }

    /// The smallest bucket edge (µs) that at least a fraction `q` of the durations do not exceed;
    /// `None` when that is the open last bucket or nothing was counted.
    pub fn quantile_edge_us(&self, q: f64) -> Option<u64> {
        let counts = self.counts();
        let n: u64 = counts.iter().sum();
        if n == 0 {
            return None;
        }
        let want = (q.clamp(0.0, 1.0) * n as f64).ceil() as u64;
        let mut seen = 0;
        for (k, c) in counts.iter().enumerate() {
            seen += c;
            if seen >= want {
                return HISTOGRAM_EDGES_US.get(k).copied();
            }
        }
        None
    }
}

/// What the generic connection reads.
#[derive(Debug)]
pub enum WireIn {
    /// A binary message.
    Binary(Bytes),
    /// A text message (refused: the protocol is binary).
    Text,
    /// The peer closed.
    Close,
}

/// What the generic connection writes.
#[derive(Debug)]
pub enum WireOut {
    /// A binary message.
    Binary(Bytes),
    /// Close with a code and reason.
    Close(u16, String),
}

/// The relay: storage, loaded rooms, the group-commit writer.
pub struct Relay<S: LogStore> {
    inner: Arc<Inner<S>>,
}

struct Inner<S> {
    store: Arc<S>,
    cfg: RelayConfig,
    admission: Option<Admission>,
    rooms: Mutex<HashMap<String, mpsc::Sender<RoomCmd>>>,
    writer: mpsc::Sender<WriteReq>,
    next_peer: AtomicU64,
    stats: RelayStats,
}

struct WriteReq {
    session: String,
    changes: Vec<(Vec<u8>, i64)>,
    reply: oneshot::Sender<Result<i64, String>>,
}

impl<S: LogStore> Clone for Relay<S> {
    fn clone(&self) -> Self {
        Self {
            inner: self.inner.clone(),
        }
    }
}

impl<S: LogStore> Relay<S> {
    /// A relay over `store` (must be called inside a tokio runtime: it spawns the writer).
    pub fn new(store: S, cfg: RelayConfig, admission: Option<Admission>) -> Self {
        let (writer, rx) = mpsc::channel(4096);
        let store = Arc::new(store);
        let inner = Arc::new(Inner {
            store: store.clone(),
            cfg,
            admission,
            rooms: Mutex::new(HashMap::new()),
            writer,
            next_peer: AtomicU64::new(1),
            stats: RelayStats::default(),
        });
        // The writer holds the relay weakly (for its counters): it ends when the last room and
        // connection let go of the relay and its channel closes.
        tokio::spawn(writer_task(store, rx, Arc::downgrade(&inner)));
        Self { inner }
    }

    /// The counters.
    pub fn stats(&self) -> &RelayStats {
        &self.inner.stats
    }

    /// The limits.
    pub fn config(&self) -> &RelayConfig {
        &self.inner.cfg
    }

    /// Accepts connections forever.
    pub async fn serve(&self, listener: TcpListener) -> std::io::Result<()> {
        loop {
            let (stream, _) = listener.accept().await?;
            let relay = self.clone();
            tokio::spawn(async move { relay.handle_tcp(stream).await });
        }
    }

    /// One TCP connection: the HTTP request is checked (token, session) before the upgrade.
    pub async fn handle_tcp(&self, stream: TcpStream) {
        let _ = stream.set_nodelay(true);
        let cfg = &self.inner.cfg;
        let head =
            match tokio::time::timeout(cfg.handshake_timeout, peek_request_head(&stream)).await {
                Ok(Ok(head)) => head,
                Ok(Err(why)) => return refuse_http(stream, 400, &why, &self.inner.stats).await,
                Err(_) => {
                    return refuse_http(
                        stream,
                        408,
                        "no request within the handshake timeout",
                        &self.inner.stats,
                    )
                    .await;
                }
            };
        let grant = match self.authorize(&head).await {
            Ok(grant) => grant,
            Err((status, why)) => {
                return refuse_http(stream, status, &why, &self.inner.stats).await;
            }
        };
        let ws_cfg = crate::protocol::ws_config()
            .max_message_size(Some(cfg.max_message_bytes))
            .max_frame_size(Some(cfg.max_frame_bytes));
        let ws = match tokio::time::timeout(
            cfg.handshake_timeout,
            tokio_tungstenite::accept_async_with_config(stream, Some(ws_cfg)),
        )
        .await
        {
            Ok(Ok(ws)) => ws,
            _ => {
                self.inner
                    .stats
                    .refused_handshakes
                    .fetch_add(1, Ordering::Relaxed);
                return;
            }
        };
        self.inner.stats.connections.fetch_add(1, Ordering::Relaxed);
        let (sink, stream) = ws.split();
        let incoming = stream.filter_map(|m| async move {
            match m {
                Ok(WsMessage::Binary(b)) => Some(Ok(WireIn::Binary(b))),
                Ok(WsMessage::Text(_)) => Some(Ok(WireIn::Text)),
                Ok(WsMessage::Close(_)) => Some(Ok(WireIn::Close)),
                Ok(_) => None,
                Err(e) => Some(Err(e.to_string())),
            }
        });
        let outgoing = sink.with(|w: WireOut| async move {
            Ok::<_, tokio_tungstenite::tungstenite::Error>(match w {
                WireOut::Binary(b) => WsMessage::Binary(b),
                WireOut::Close(code, reason) => WsMessage::Close(Some(CloseFrame {
                    code: CloseCode::from(code),
                    reason: reason.into(),
                })),
            })
        });
        let token = head.token.clone();
        self.connection_with_token(grant, token, Box::pin(incoming), Box::pin(outgoing))
            .await;
    }

    async fn authorize(&self, head: &RequestHead) -> Result<Grant, (u16, String)> {
        let session = head.path.trim_start_matches('/');
        if session.is_empty()
            || session.len() > 128
            || !session
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return Err((
                404,
                format!("no session at path {:?}: use /SESSION_ID", head.path),
            ));
        }
        let Some(token) = head.token.as_deref() else {
            return Err((401, "no token: send Authorization: Bearer TOKEN".into()));
        };
        match self.inner.store.check_token(token).await {
            Ok(Some(grant)) if grant.session == session => Ok(grant),
            Ok(Some(grant)) => Err((
                403,
                format!("this token is for session {}, not {session}", grant.session),
            )),
            Ok(None) => Err((401, "invalid or revoked token".into())),
            Err(e) => Err((500, format!("storage: {e}"))),
        }
    }

    /// Serves one authorized peer over any transport: joins its room, then relays until either side
    /// closes.
    pub async fn connection<I, O>(&self, grant: Grant, incoming: I, outgoing: O)
    where
        I: Stream<Item = Result<WireIn, String>> + Unpin + Send,
        O: Sink<WireOut> + Unpin + Send + 'static,
    {
        self.connection_with_token(grant, None, incoming, outgoing)
            .await
    }

    /// [`Self::connection`], checking `token` again every [`RelayConfig::token_recheck`]: once it
    /// is revoked the connection closes with [`close::REVOKED`].
    pub async fn connection_with_token<I, O>(
        &self,
        grant: Grant,
        token: Option<String>,
        mut incoming: I,
        mut outgoing: O,
    ) where
        I: Stream<Item = Result<WireIn, String>> + Unpin + Send,
        O: Sink<WireOut> + Unpin + Send + 'static,
    {
        let cfg = self.inner.cfg.clone();
        let peer = self.inner.next_peer.fetch_add(1, Ordering::Relaxed);
        let (tx, mut rx) = mpsc::channel::<Bytes>(cfg.send_queue);
        let (control, mut control_rx) = mpsc::channel::<(u16, String)>(1);
        let (done_tx, mut done_rx) = watch::channel(false);
        let writer = tokio::spawn(async move {
            loop {
                tokio::select! {
                    biased;
                    c = control_rx.recv() => {
                        let (code, reason) = c.unwrap_or((1000, String::new()));
                        // What was queued before the close (an error message saying why) goes
                        // first; a peer that does not drain gets two seconds, then the socket goes.
                        let _ = tokio::time::timeout(Duration::from_secs(2), async {
                            while let Ok(f) = rx.try_recv() {
                                if outgoing.feed(WireOut::Binary(f)).await.is_err() {
                                    break;
                                }
                            }
                            let _ = outgoing.send(WireOut::Close(code, reason)).await;
                        })
                        .await;
                        break;
                    }
                    f = rx.recv() => match f {
                        Some(f) => {
                            // Write what is queued, then flush once: one syscall for a burst.
                            let mut ok = outgoing.feed(WireOut::Binary(f)).await.is_ok();
                            let mut n = 0;
                            while ok && n < 256 {
                                match rx.try_recv() {
                                    Ok(f) => ok = outgoing.feed(WireOut::Binary(f)).await.is_ok(),
                                    Err(_) => break,
                                }
                                n += 1;
                            }
                            if !ok || outgoing.flush().await.is_err() { break; }
                        }
                        None => { let _ = outgoing.send(WireOut::Close(1000, "bye".into())).await; break; }
                    },
                }
            }
            let _ = tokio::time::timeout(Duration::from_secs(2), outgoing.close()).await;
            let _ = done_tx.send(true);
        });
        let room = match self.join(&grant, peer, tx.clone(), control.clone()).await {
            Ok(room) => room,
            Err(why) => {
                let _ = control.try_send((1011, why));
                let _ = tokio::time::timeout(Duration::from_secs(5), writer).await;
                return;
            }
        };
        let mut bucket = Bucket::new(cfg.rate_messages, cfg.burst_messages);
        let mut bytes_bucket = Bucket::new(cfg.rate_bytes, cfg.burst_bytes);
        let shut = |code: u16, why: String| {
            let _ = control.try_send((code, why));
        };
        // Connections that joined together would all query storage in the same instant, in front
        // of the writer: each starts at its own offset within the period (still one check per
        // period).
        let offset = cfg.token_recheck.mul_f64((peer % 64) as f64 / 64.0);
        let mut recheck = tokio::time::interval_at(
            tokio::time::Instant::now() + offset + cfg.token_recheck / 64,
            cfg.token_recheck,
        );
        recheck.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let idle = tokio::time::sleep(cfg.idle_timeout);
        tokio::pin!(idle);
        loop {
            let next = tokio::select! {
                _ = done_rx.changed() => break,
                _ = recheck.tick(), if token.is_some() => {
                    let still = match token.as_deref() {
                        Some(t) => self.inner.store.check_token(t).await,
                        None => continue,
                    };
                    match still {
                        Ok(Some(g)) if g.session == grant.session => continue,
                        Ok(_) => {
                            shut(close::REVOKED, "the token was revoked".into());
                            break;
                        }
                        // Storage trouble is not a revocation: check again at the next tick.
                        Err(_) => continue,
                    }
                }
                _ = &mut idle => Err(()),
                n = incoming.next() => Ok(n),
            };
            idle.as_mut()
                .reset(tokio::time::Instant::now() + cfg.idle_timeout);
            let bytes = match next {
                Err(_) => {
                    shut(
                        close::IDLE,
                        format!("no message for {} s", cfg.idle_timeout.as_secs()),
                    );
                    break;
                }
                Ok(None) | Ok(Some(Ok(WireIn::Close))) => break,
                Ok(Some(Err(e))) => {
                    let code = if e.contains("too long")
                        || e.contains("too big")
                        || e.contains("Space limit")
                    {
                        1009
                    } else {
                        close::INVALID_MESSAGE
                    };
                    shut(code, truncate(&format!("transport error: {e}")));
                    break;
                }
                Ok(Some(Ok(WireIn::Text))) => {
                    shut(
                        1003,
                        "text messages are not part of the protocol: send binary".into(),
                    );
                    break;
                }
                Ok(Some(Ok(WireIn::Binary(b)))) => b,
            };
            if !bucket.take(1.0) || !bytes_bucket.take(bytes.len() as f64) {
                shut(
                    close::RATE_LIMITED,
                    format!("rate limit of {} messages/s exceeded", cfg.rate_messages),
                );
                break;
            }
            let msg = match Message::decode(&bytes) {
                Ok(m) => m,
                Err(e) => {
                    shut(close::INVALID_MESSAGE, truncate(&e));
                    break;
                }
            };
            let cmd = match msg {
                Message::Sync(m) => RoomCmd::Sync { peer, message: m },
                Message::Changes(changes) => {
                    if !grant.role.can_write() {
                        let m = format!(
                            "{} is a viewer: viewers cannot change the session",
                            grant.user
                        );
                        let _ = tx.try_send(Bytes::from(
                            Message::Error {
                                code: close::FORBIDDEN,
                                message: m.clone(),
                            }
                            .encode(),
                        ));
                        shut(close::FORBIDDEN, m);
                        break;
                    }
                    if changes.len() > cfg.max_changes_per_message {
                        shut(
                            close::INVALID_MESSAGE,
                            format!(
                                "{} changes in one message (at most {})",
                                changes.len(),
                                cfg.max_changes_per_message
                            ),
                        );
                        break;
                    }
                    RoomCmd::Changes {
                        peer,
                        changes,
                        received: Instant::now(),
                    }
                }
                Message::Presence(p) => {
                    if let Err(e) = p.validate() {
                        shut(close::INVALID_MESSAGE, e);
                        break;
                    }
                    RoomCmd::Presence { peer, presence: p }
                }
                Message::Ping(n) => {
                    let _ = tx.try_send(Bytes::from(Message::Pong(n).encode()));
                    continue;
                }
                Message::Pong(_) => continue,
                other => {
                    shut(
                        close::INVALID_MESSAGE,
                        format!("a client does not send {} messages", other.kind()),
                    );
                    break;
                }
            };
            if room.send(cmd).await.is_err() {
                shut(1011, "the room stopped".into());
                break;
            }
        }
        let _ = room.send(RoomCmd::Leave { peer }).await;
        drop(tx);
        let mut writer = writer;
        if tokio::time::timeout(Duration::from_secs(5), &mut writer)
            .await
            .is_err()
        {
            // A peer whose socket never drains: drop it rather than keep the task forever.
            writer.abort();
        }
    }

    async fn join(
        &self,
        grant: &Grant,
        peer: u64,
        tx: mpsc::Sender<Bytes>,
        control: mpsc::Sender<(u16, String)>,
    ) -> Result<mpsc::Sender<RoomCmd>, String> {
        for _ in 0..3 {
            let room = {
                let mut rooms = self.inner.rooms.lock().map_err(|_| "rooms lock poisoned")?;
                match rooms.get(&grant.session) {
                    Some(r) if !r.is_closed() => r.clone(),
                    _ => {
                        let (rtx, rrx) = mpsc::channel(4096);
                        rooms.insert(grant.session.clone(), rtx.clone());
                        tokio::spawn(room_task(
                            self.inner.clone(),
                            grant.session.clone(),
                            rtx.clone(),
                            rrx,
                        ));
                        rtx
                    }
                }
            };
            let (reply, wait) = oneshot::channel();
            let join = RoomCmd::Join {
                peer,
                user: grant.user.clone(),
                role: grant.role,
                tx: tx.clone(),
                control: control.clone(),
                reply,
            };
            if room.send(join).await.is_err() {
                continue;
            }
            match wait.await {
                Ok(Ok(())) => return Ok(room),
                Ok(Err(why)) => return Err(why),
                Err(_) => continue,
            }
        }
        Err("could not join the session's room".into())
    }
}

fn truncate(s: &str) -> String {
    // Close reasons must fit a control frame (123 bytes).
    let mut out = String::new();
    for c in s.chars() {
        if out.len() + c.len_utf8() > 120 {
            break;
        }
        out.push(c);
    }
    out
}

/// A token bucket.
struct Bucket {
    rate: f64,
    burst: f64,
    level: f64,
    at: Instant,
}

impl Bucket {
    fn new(rate: f64, burst: f64) -> Self {
        Self {
            rate,
            burst,
            level: burst,
            at: Instant::now(),
        }
    }

    fn take(&mut self, n: f64) -> bool {
        let now = Instant::now();
        self.level =
            (self.level + self.rate * now.duration_since(self.at).as_secs_f64()).min(self.burst);
        self.at = now;
        if self.level >= n {
            self.level -= n;
            true
        } else {
            false
        }
    }
}

/// The parts of the HTTP upgrade request the relay needs.
#[derive(Debug)]
struct RequestHead {
    path: String,
    token: Option<String>,
}

/// Reads the request head without consuming it (the WebSocket handshake reads it again).
async fn peek_request_head(stream: &TcpStream) -> Result<RequestHead, String> {
    let mut buf = vec![0u8; 8192];
    loop {
        let n = stream.peek(&mut buf).await.map_err(|e| e.to_string())?;
        if n == 0 {
            return Err("connection closed before the request".into());
        }
        if let Some(end) = buf[..n].windows(4).position(|w| w == b"\r\n\r\n") {
            return parse_request_head(&buf[..end]);
        }
        if n == buf.len() {
            return Err("request head larger than 8 KiB".into());
        }
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
}

fn parse_request_head(head: &[u8]) -> Result<RequestHead, String> {
    let text = std::str::from_utf8(head).map_err(|_| "request head is not UTF-8".to_string())?;
    let mut lines = text.split("\r\n");
    let first = lines.next().unwrap_or_default();
    let mut parts = first.split(' ');
    let (Some("GET"), Some(target)) = (parts.next(), parts.next()) else {
        return Err(format!("not a GET request: {}", truncate(first)));
    };
    let (path, query) = target.split_once('?').unwrap_or((target, ""));
    let mut token = query
        .split('&')
        .find_map(|kv| kv.strip_prefix("token="))
        .map(str::to_string);
    for line in lines {
        if let Some((name, value)) = line.split_once(':')
            && name.trim().eq_ignore_ascii_case("authorization")
            && let Some(t) = value.trim().strip_prefix("Bearer ")
        {
            token = Some(t.trim().to_string());
        }
    }
    Ok(RequestHead {
        path: path.to_string(),
        token,
    })
}

async fn refuse_http(mut stream: TcpStream, status: u16, why: &str, stats: &RelayStats) {
    stats.refused_handshakes.fetch_add(1, Ordering::Relaxed);
    let text = match status {
        400 => "Bad Request",
        401 => "Unauthorized",
        403 => "Forbidden",
        404 => "Not Found",
        408 => "Request Timeout",
        _ => "Internal Server Error",
    };
    let body = format!("{why}\n");
    let response = format!(
        "HTTP/1.1 {status} {text}\r\nContent-Type: text/plain; charset=utf-8\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    let _ = stream.write_all(response.as_bytes()).await;
    let _ = stream.shutdown().await;
}

/// The group-commit writer: every request waiting when a transaction starts goes into it.
async fn writer_task<S: LogStore>(
    store: Arc<S>,
    mut rx: mpsc::Receiver<WriteReq>,
    inner: std::sync::Weak<Inner<S>>,
) {
    while let Some(first) = rx.recv().await {
        let mut batch = vec![first];
        while batch.len() < 1024 {
            match rx.try_recv() {
                Ok(r) => batch.push(r),
                Err(_) => break,
            }
        }
        let refs: Vec<Vec<(&[u8], i64)>> = batch
            .iter()
            .map(|r| r.changes.iter().map(|(b, n)| (b.as_slice(), *n)).collect())
            .collect();
        let items: Vec<crate::persist::BatchEntry<'_>> = batch
            .iter()
            .zip(&refs)
            .map(|(r, c)| (r.session.as_str(), c.as_slice()))
            .collect();
        let began = Instant::now();
        let result = store.append_batch(&items).await;
        if let Some(inner) = inner.upgrade() {
            inner.stats.commit.record(began.elapsed());
        }
        match result {
            Ok(seqs) => {
                drop(items);
                drop(refs);
                for (req, s) in batch.into_iter().zip(seqs) {
                    let _ = req.reply.send(Ok(s.last().copied().unwrap_or(0)));
                }
            }
            Err(_) => {
                // Isolate the failing request: store the others one by one.
                drop(items);
                drop(refs);
                for req in batch {
                    let c: Vec<(&[u8], i64)> = req
                        .changes
                        .iter()
                        .map(|(b, n)| (b.as_slice(), *n))
                        .collect();
                    let r = store
                        .append_batch(&[(req.session.as_str(), c.as_slice())])
                        .await
                        .map(|s| s.first().and_then(|s| s.last()).copied().unwrap_or(0));
                    let _ = req.reply.send(r);
                }
            }
        }
    }
}

enum RoomCmd {
    Join {
        peer: u64,
        user: String,
        role: Role,
        tx: mpsc::Sender<Bytes>,
        control: mpsc::Sender<(u16, String)>,
        reply: oneshot::Sender<Result<(), String>>,
    },
    Leave {
        peer: u64,
    },
    Changes {
        peer: u64,
        changes: Vec<Vec<u8>>,
        /// When its frame was decoded.
        received: Instant,
    },
    Sync {
        peer: u64,
        message: Vec<u8>,
    },
    Presence {
        peer: u64,
        presence: Presence,
    },
}

struct PeerSlot {
    user: String,
    role: Role,
    tx: mpsc::Sender<Bytes>,
    control: mpsc::Sender<(u16, String)>,
    sync: SyncPeer,
    presence: Bucket,
}

/// The relay's replica of one session.
struct Room<S: LogStore> {
    id: String,
    inner: Arc<Inner<S>>,
    loaded: LoadedSession,
    peers: BTreeMap<u64, PeerSlot>,
    /// Which user each actor writes for.
    actor_users: HashMap<[u8; 16], String>,
    /// Each actor's last change seq.
    actor_seq: HashMap<Vec<u8>, u64>,
    op_ids: HashSet<OpId>,
    /// The automerge ids of the op list's chunks.
    chunks: HashSet<(u64, Vec<u8>)>,
    /// The hashes of the changes the document holds (looked up for every change and dependency
    /// checked; automerge's own lookup by hash was 3 % of the relay's CPU under load).
    known: HashSet<ChangeHash>,
    /// The automerge id of the op list.
    list_obj: automerge::legacy::OpId,
}

/// The relay's own actor (it never writes ops).
pub fn relay_actor() -> ActorId {
    ActorId::for_name("hairbrush relay")
}

/// The automerge id of the op list object: made by the genesis change, the same in every replica.
fn ops_list_id(session: &str) -> Result<automerge::legacy::OpId, String> {
    let mut genesis = SessionDoc::new(session, relay_actor()).map_err(|e| e.to_string())?;
    let changes = genesis.all_changes();
    let first = changes.first().ok_or("no genesis change")?;
    let change = parse_changes(first)
        .map_err(|e| e.to_string())?
        .pop()
        .ok_or("no genesis change")?;
    let expanded = change.decode();
    let k = expanded
        .operations
        .iter()
        .position(|o| matches!(o.action, OpType::Make(automerge::ObjType::List)))
        .ok_or("genesis has no list")?;
    Ok(automerge::legacy::OpId(
        expanded.start_op.get() + k as u64,
        expanded.actor_id.clone(),
    ))
}

async fn room_task<S: LogStore>(
    inner: Arc<Inner<S>>,
    id: String,
    me: mpsc::Sender<RoomCmd>,
    mut rx: mpsc::Receiver<RoomCmd>,
) {
    let mut room = match Room::load(inner.clone(), id.clone()).await {
        Ok(r) => r,
        Err(why) => {
            // Answer every waiting join with the reason, then go away.
            rx.close();
            while let Some(cmd) = rx.recv().await {
                if let RoomCmd::Join { reply, .. } = cmd {
                    let _ = reply.send(Err(why.clone()));
                }
            }
            remove_room(&inner, &id, &me);
            return;
        }
    };
    loop {
        let first = if room.peers.is_empty() {
            match tokio::time::timeout(inner.cfg.room_idle, rx.recv()).await {
                Ok(Some(c)) => c,
                Ok(None) | Err(_) => break,
            }
        } else {
            match rx.recv().await {
                Some(c) => c,
                None => break,
            }
        };
        // Let the connections that are ready deliver what they hold first (one turn of the
        // scheduler): under load the batch is then larger, and every batch costs one automerge call,
        // one durable write and one frame per peer whatever its size.
        tokio::task::yield_now().await;
        let mut batch = vec![first];
        while batch.len() < 1024 {
            match rx.try_recv() {
                Ok(c) => batch.push(c),
                Err(_) => break,
            }
        }
        room.process(batch).await;
    }
    remove_room(&inner, &id, &me);
    rx.close();
    while let Some(cmd) = rx.recv().await {
        // Joins that raced the unload retry on a fresh room (their reply is dropped).
        drop(cmd);
    }
}

fn remove_room<S>(inner: &Inner<S>, id: &str, me: &mpsc::Sender<RoomCmd>) {
    if let Ok(mut rooms) = inner.rooms.lock()
        && rooms.get(id).is_some_and(|r| r.same_channel(me))
    {
        rooms.remove(id);
    }
}

/// The change bytes the relay forwards in one message at most (a single larger change goes alone).
const FORWARD_FRAME_BYTES: usize = MAX_MESSAGE_BYTES / 4;

/// A checked change and its inserts into the op list, to apply.
type ToApply = (automerge::Change, Vec<ListInsert>);

/// What the checks of one `Changes` message found.
#[derive(Default)]
struct Checked {
    /// The fresh changes, in message order.
    fresh: Vec<Admitted>,
    /// The fresh changes with their inserts, to apply.
    to_apply: Vec<ToApply>,
    /// Their ops, in message order.
    new_ops: Vec<Op>,
    hashes: HashSet<ChangeHash>,
    /// Changes the document already has (acknowledged again).
    dups: Vec<ChangeHash>,
    seqs: HashMap<Vec<u8>, u64>,
    new_chunks: Vec<(u64, Vec<u8>)>,
}

/// The checked changes of a batch, waiting to be applied together.
#[derive(Default)]
struct Staged {
    /// The messages, for the one-by-one retry when the batch does not apply.
    messages: Vec<StagedMessage>,
    changes: Vec<ToApply>,
    new_ops: Vec<Op>,
    admitted: Vec<Admitted>,
}

/// One checked `Changes` message of a batch.
struct StagedMessage {
    peer: u64,
    user: String,
    role: Role,
    changes: Vec<Vec<u8>>,
    /// Its changes that were already stored (acknowledged again once the batch applies).
    dups: Vec<ChangeHash>,
}

/// A change that passed the checks, waiting to be stored.
struct Admitted {
    peer: u64,
    bytes: Vec<u8>,
    hash: ChangeHash,
    n_ops: i64,
}

impl<S: LogStore> Room<S> {
    async fn load(inner: Arc<Inner<S>>, id: String) -> Result<Self, String> {
        let loaded = load_session(&*inner.store, &id, relay_actor())
            .await
            .map_err(|e| format!("loading session {id}: {e}"))?;
        let list_obj = ops_list_id(&id)?;
        let mut room = Self {
            id,
            inner,
            loaded,
            peers: BTreeMap::new(),
            actor_users: HashMap::new(),
            actor_seq: HashMap::new(),
            op_ids: HashSet::new(),
            chunks: HashSet::new(),
            known: HashSet::new(),
            list_obj,
        };
        room.index();
        Ok(room)
    }

    /// Rebuilds who-writes-for-whom, seqs and op ids from the document.
    fn index(&mut self) {
        self.actor_users.clear();
        self.op_ids.clear();
        // The genesis actor and the relay's own actor write for nobody.
        self.actor_users.insert(
            ActorId::for_name(&format!("genesis:{}", self.id)).0,
            String::new(),
        );
        self.actor_users.insert(relay_actor().0, String::new());
        for op in self.loaded.doc.ops() {
            self.actor_users
                .entry(op.id.actor.0)
                .or_insert_with(|| op.author.clone());
            self.op_ids.insert(op.id);
        }
        let (seqs, hashes) = self.loaded.doc.change_index();
        self.actor_seq = seqs.into_iter().collect();
        self.chunks = self.loaded.doc.chunk_ids().into_iter().collect();
        self.known = hashes.into_iter().collect();
    }

    async fn reload(&mut self) {
        self.inner
            .stats
            .room_reloads
            .fetch_add(1, Ordering::Relaxed);
        match load_session(&*self.inner.store, &self.id, relay_actor()).await {
            Ok(l) => {
                self.loaded = l;
                self.index();
            }
            Err(e) => {
                // Storage itself failed: close everyone; the room restarts on the next join.
                for slot in self.peers.values() {
                    let _ = slot
                        .control
                        .try_send((1011, truncate(&format!("session reload failed: {e}"))));
                }
                self.peers.clear();
            }
        }
    }

    fn send(&mut self, peer: u64, frame: Bytes) {
        let slow = match self.peers.get(&peer) {
            Some(slot) => match slot.tx.try_send(frame) {
                Ok(()) => false,
                Err(mpsc::error::TrySendError::Full(_)) => true,
                Err(mpsc::error::TrySendError::Closed(_)) => {
                    self.peers.remove(&peer);
                    false
                }
            },
            None => false,
        };
        if slow && let Some(slot) = self.peers.remove(&peer) {
            self.inner.stats.slow_peers.fetch_add(1, Ordering::Relaxed);
            let _ = slot.control.try_send((
                close::TOO_SLOW,
                "send queue full: reconnect to catch up".into(),
            ));
        }
    }

    fn refuse(&mut self, peer: u64, why: String) {
        self.inner
            .stats
            .changes_refused
            .fetch_add(1, Ordering::Relaxed);
        let frame = Bytes::from(
            Message::Error {
                code: close::REFUSED,
                message: why.clone(),
            }
            .encode(),
        );
        self.send(peer, frame);
        if let Some(slot) = self.peers.remove(&peer) {
            let _ = slot
                .control
                .try_send((close::REFUSED, truncate(&format!("change refused: {why}"))));
        }
    }

    async fn process(&mut self, batch: Vec<RoomCmd>) {
        let mut admitted: Vec<Admitted> = Vec::new();
        let mut acks: BTreeMap<u64, Vec<ChangeHash>> = BTreeMap::new();
        let mut syncs: Vec<(u64, Vec<u8>)> = Vec::new();
        let mut batch_hashes: HashSet<ChangeHash> = HashSet::new();
        let mut staged = Staged::default();
        let mut arrivals = Vec::new();
        for cmd in batch {
            match cmd {
                RoomCmd::Join {
                    peer,
                    user,
                    role,
                    tx,
                    control,
                    reply,
                } => {
                    // The welcome counts the ops of the changes checked before it.
                    self.settle(&mut staged, &mut admitted, &mut acks, &mut batch_hashes)
                        .await;
                    let welcome = Message::Welcome {
                        session: self.id.clone(),
                        user: user.clone(),
                        role: role.as_str().to_string(),
                        n_ops: self.loaded.doc.ops().len() as u64,
                    };
                    let rate = self.inner.cfg.presence_per_s;
                    self.peers.insert(
                        peer,
                        PeerSlot {
                            user,
                            role,
                            tx,
                            control,
                            sync: SyncPeer::new_read_only(),
                            presence: Bucket::new(rate, rate),
                        },
                    );
                    self.send(peer, Bytes::from(welcome.encode()));
                    let _ = reply.send(Ok(()));
                }
                RoomCmd::Leave { peer } => {
                    if let Some(slot) = self.peers.remove(&peer) {
                        let left = Bytes::from(
                            Message::PeerLeft {
                                user: slot.user,
                                peer,
                            }
                            .encode(),
                        );
                        let others: Vec<u64> = self.peers.keys().copied().collect();
                        for p in others {
                            self.send(p, left.clone());
                        }
                    }
                }
                RoomCmd::Presence { peer, presence } => {
                    let Some(slot) = self.peers.get_mut(&peer) else {
                        continue;
                    };
                    if !slot.presence.take(1.0) {
                        continue;
                    }
                    let frame = Bytes::from(
                        Message::PeerPresence {
                            user: slot.user.clone(),
                            peer,
                            presence,
                        }
                        .encode(),
                    );
                    for (p, s) in &self.peers {
                        if *p != peer {
                            // Presence is ephemeral: a full queue drops it instead of the peer.
                            let _ = s.tx.try_send(frame.clone());
                        }
                    }
                }
                RoomCmd::Sync { peer, message } => syncs.push((peer, message)),
                RoomCmd::Changes {
                    peer,
                    changes,
                    received,
                } => {
                    arrivals.push(received);
                    let Some(slot) = self.peers.get(&peer) else {
                        continue;
                    };
                    let (user, role) = (slot.user.clone(), slot.role);
                    match self.check_message(peer, &user, role, &changes, &batch_hashes) {
                        Ok(checked) => {
                            let (fresh, to_apply, new_ops, dups) =
                                self.note_checked(checked, &mut batch_hashes);
                            staged.admitted.extend(fresh);
                            staged.changes.extend(to_apply);
                            staged.new_ops.extend(new_ops);
                            staged.messages.push(StagedMessage {
                                peer,
                                user,
                                role,
                                changes,
                                dups,
                            });
                        }
                        Err(why) => self.refuse(peer, why),
                    }
                }
            }
        }
        self.settle(&mut staged, &mut admitted, &mut acks, &mut batch_hashes)
            .await;
        self.flush(admitted, &mut acks).await;
        let now = Instant::now();
        for t in arrivals {
            self.inner
                .stats
                .residence
                .record(now.saturating_duration_since(t));
        }
        for (peer, hashes) in acks {
            if !hashes.is_empty() {
                let frame =
                    Bytes::from(Message::Ack(hashes.iter().map(|h| h.0).collect()).encode());
                self.send(peer, frame);
            }
        }
        for (peer, message) in syncs {
            let Some(slot) = self.peers.get_mut(&peer) else {
                continue;
            };
            let reply = match slot.sync.receive(&mut self.loaded.doc, &message) {
                Ok(_) => match slot.sync.generate(&mut self.loaded.doc) {
                    Some(m) => Message::Sync(m),
                    None => Message::SyncDone,
                },
                Err(e) => {
                    let why = format!("invalid sync message: {e}");
                    if let Some(slot) = self.peers.remove(&peer) {
                        let _ = slot
                            .control
                            .try_send((close::INVALID_MESSAGE, truncate(&why)));
                    }
                    continue;
                }
            };
            self.send(peer, Bytes::from(reply.encode()));
        }
    }

    /// Stores admitted changes durably, then forwards them to the other peers and queues their
    /// acknowledgements. When storage fails, nobody hears of them and the document forgets them.
    async fn flush(&mut self, admitted: Vec<Admitted>, acks: &mut BTreeMap<u64, Vec<ChangeHash>>) {
        if admitted.is_empty() {
            return;
        }
        let (reply, wait) = oneshot::channel();
        let req = WriteReq {
            session: self.id.clone(),
            changes: admitted
                .iter()
                .map(|a| (a.bytes.clone(), a.n_ops))
                .collect(),
            reply,
        };
        let asked = Instant::now();
        let stored = match self.inner.writer.send(req).await {
            Ok(()) => wait
                .await
                .unwrap_or_else(|_| Err("the writer stopped".into())),
            Err(_) => Err("the writer stopped".into()),
        };
        self.inner.stats.write_wait.record(asked.elapsed());
        match stored {
            Ok(last_seq) => {
                self.loaded.last_seq = last_seq;
                self.inner
                    .stats
                    .changes_stored
                    .fetch_add(admitted.len() as u64, Ordering::Relaxed);
                // One frame per peer with everything of the batch it did not send (a replica
                // applies a frame's changes in one call): the same frame for every peer that sent
                // nothing, one of its own for each sender.
                let senders: BTreeSet<u64> = admitted.iter().map(|a| a.peer).collect();
                let frames_without = |from: Option<u64>| {
                    let mut frames = Vec::new();
                    let (mut list, mut bytes) = (Vec::new(), 0usize);
                    for a in admitted.iter().filter(|a| Some(a.peer) != from) {
                        // Well under what a peer accepts in one message.
                        if !list.is_empty() && bytes + a.bytes.len() > FORWARD_FRAME_BYTES {
                            frames.push(Bytes::from(
                                Message::Changes(std::mem::take(&mut list)).encode(),
                            ));
                            bytes = 0;
                        }
                        bytes += a.bytes.len();
                        list.push(a.bytes.clone());
                    }
                    if !list.is_empty() {
                        frames.push(Bytes::from(Message::Changes(list).encode()));
                    }
                    frames
                };
                let for_all = if self.peers.keys().any(|p| !senders.contains(p)) {
                    frames_without(None)
                } else {
                    Vec::new()
                };
                let mut own: BTreeMap<u64, Vec<Bytes>> = BTreeMap::new();
                for &from in &senders {
                    own.insert(from, frames_without(Some(from)));
                }
                let peers: Vec<u64> = self.peers.keys().copied().collect();
                for p in peers {
                    for frame in own.get(&p).unwrap_or(&for_all) {
                        self.send(p, frame.clone());
                    }
                }
                for a in &admitted {
                    acks.entry(a.peer).or_default().push(a.hash);
                }
                snapshot_in_background(&self.inner.store, &self.id, &mut self.loaded);
            }
            Err(why) => {
                let senders: BTreeSet<u64> = admitted.iter().map(|a| a.peer).collect();
                for p in senders {
                    acks.remove(&p);
                    self.refuse(p, format!("storage failed, nothing was stored: {why}"));
                }
                self.reload().await;
            }
        }
    }

    /// Applies the staged changes of a batch to the in-memory document in one call (automerge's
    /// cost per call dominates: eight changes applied together cost about a third each of eight
    /// applied one by one, `cargo bench -p hairbrush-sync --bench doc`), then checks the new ops'
    /// list positions. What passes joins `admitted`. When the batch does not apply or an op breaks
    /// the reference rules, what was admitted before is stored, the room reloads, and the staged
    /// messages are retried one by one, so that only the offending peer is refused.
    async fn settle(
        &mut self,
        staged: &mut Staged,
        admitted: &mut Vec<Admitted>,
        acks: &mut BTreeMap<u64, Vec<ChangeHash>>,
        batch_hashes: &mut HashSet<ChangeHash>,
    ) {
        let staged = std::mem::take(staged);
        if staged.messages.is_empty() {
            return;
        }
        let applied = if staged.changes.is_empty() {
            Ok(())
        } else {
            self.apply_checked(staged.changes, &staged.new_ops)
        };
        match applied {
            Ok(()) => {
                for m in staged.messages {
                    acks.entry(m.peer).or_default().extend(m.dups);
                }
                admitted.extend(staged.admitted);
            }
            Err(_) => {
                self.store_and_reload(admitted, acks, batch_hashes).await;
                for StagedMessage {
                    peer,
                    user,
                    role,
                    changes,
                    ..
                } in staged.messages
                {
                    if !self.peers.contains_key(&peer) {
                        continue;
                    }
                    match self.admit_one(peer, &user, role, &changes, batch_hashes) {
                        Ok((mut new, dups)) => {
                            acks.entry(peer).or_default().extend(dups);
                            admitted.append(&mut new);
                        }
                        Err((why, touched)) => {
                            self.refuse(peer, why);
                            if touched {
                                // Store what passed before, then forget the refused change.
                                self.store_and_reload(admitted, acks, batch_hashes).await;
                            }
                        }
                    }
                }
            }
        }
    }

    /// Stores what was admitted so far, forgets the rest of the batch and reloads the document from
    /// storage (after a change that touched the in-memory document was refused).
    async fn store_and_reload(
        &mut self,
        admitted: &mut Vec<Admitted>,
        acks: &mut BTreeMap<u64, Vec<ChangeHash>>,
        batch_hashes: &mut HashSet<ChangeHash>,
    ) {
        self.flush(std::mem::take(admitted), acks).await;
        batch_hashes.clear();
        self.reload().await;
    }

    /// Checks one `Changes` message and applies what passes to the in-memory document on its own
    /// (the retry of a batch that did not apply). Returns the admitted changes and the hashes of
    /// duplicates (already stored: acknowledged again). The error says why, and whether the
    /// document was touched (then the room must reload).
    fn admit_one(
        &mut self,
        peer: u64,
        user: &str,
        role: Role,
        changes: &[Vec<u8>],
        batch_hashes: &mut HashSet<ChangeHash>,
    ) -> Result<(Vec<Admitted>, Vec<ChangeHash>), (String, bool)> {
        let checked = self
            .check_message(peer, user, role, changes, batch_hashes)
            .map_err(|why| (why, false))?;
        if checked.fresh.is_empty() {
            return Ok((Vec::new(), checked.dups));
        }
        let (fresh, to_apply, new_ops, dups) = self.note_checked(checked, batch_hashes);
        self.apply_checked(to_apply, &new_ops)
            .map_err(|why| (why, true))?;
        Ok((fresh, dups))
    }

    /// Applies checked changes to the in-memory document and checks what automerge made of them.
    /// An error means the document was touched: the room must reload.
    fn apply_checked(&mut self, to_apply: Vec<ToApply>, new_ops: &[Op]) -> Result<(), String> {
        let before = self.loaded.doc.ops().len();
        let hashes: Vec<ChangeHash> = to_apply.iter().map(|c| c.0.hash()).collect();
        if let Err(e) = self.loaded.doc.apply_checked(to_apply) {
            return Err(format!("the changes do not apply: {e}"));
        }
        if self.loaded.doc.ops().len() != before + new_ops.len() {
            return Err("the changes did not insert the ops they carry".into());
        }
        // The document holds them now, whatever the reference rules say (a refusal reloads the
        // room, which rebuilds the set).
        self.known.extend(hashes);
        check_positions(self.loaded.doc.ops(), new_ops)
    }

    /// Records what a checked message brings (op ids, actors, seqs, chunks), so that the messages
    /// after it in the batch are checked against it; returns its fresh changes, parsed changes and
    /// ops, to be applied, and its duplicates.
    fn note_checked(
        &mut self,
        checked: Checked,
        batch_hashes: &mut HashSet<ChangeHash>,
    ) -> (Vec<Admitted>, Vec<ToApply>, Vec<Op>, Vec<ChangeHash>) {
        for op in &checked.new_ops {
            self.op_ids.insert(op.id);
            self.actor_users
                .entry(op.id.actor.0)
                .or_insert_with(|| op.author.clone());
        }
        for (a, s) in checked.seqs {
            self.actor_seq.insert(a, s);
        }
        self.chunks.extend(checked.new_chunks);
        batch_hashes.extend(checked.hashes);
        (
            checked.fresh,
            checked.to_apply,
            checked.new_ops,
            checked.dups,
        )
    }

    /// The checks of one `Changes` message that need no list positions; the document is not
    /// touched.
    fn check_message(
        &mut self,
        peer: u64,
        user: &str,
        role: Role,
        changes: &[Vec<u8>],
        batch_hashes: &HashSet<ChangeHash>,
    ) -> Result<Checked, String> {
        let mut parsed = Vec::new();
        for (k, bytes) in changes.iter().enumerate() {
            let mut list = parse_changes(bytes).map_err(|e| format!("change {k}: {e}"))?;
            match (list.pop(), list.is_empty()) {
                (Some(c), true) => parsed.push((bytes, c)),
                _ => {
                    return Err(format!(
                        "change {k}: one automerge change per element expected"
                    ));
                }
            }
        }
        let mut checked = Checked::default();
        let mut new_ids: HashSet<OpId> = HashSet::new();
        for (k, (bytes, change)) in parsed.into_iter().enumerate() {
            let hash = change.hash();
            if batch_hashes.contains(&hash)
                || checked.hashes.contains(&hash)
                || self.known.contains(&hash)
            {
                checked.dups.push(hash);
                continue;
            }
            let (ops, inserts) = self
                .check_change(
                    user,
                    role,
                    &change,
                    batch_hashes,
                    &checked.hashes,
                    &mut checked.seqs,
                    &mut new_ids,
                    &mut checked.new_chunks,
                )
                .map_err(|e| format!("change {k} ({}): {e}", short_hash(&hash)))?;
            checked.hashes.insert(hash);
            checked.fresh.push(Admitted {
                peer,
                bytes: bytes.clone(),
                hash,
                n_ops: ops.len() as i64,
            });
            checked.new_ops.extend(ops);
            checked.to_apply.push((change, inserts));
        }
        Ok(checked)
    }

    /// The checks of one change that need no list positions.
    #[allow(clippy::too_many_arguments)]
    fn check_change(
        &mut self,
        user: &str,
        role: Role,
        change: &automerge::Change,
        batch_hashes: &HashSet<ChangeHash>,
        message_hashes: &HashSet<ChangeHash>,
        seqs: &mut HashMap<Vec<u8>, u64>,
        ids_in_message: &mut HashSet<OpId>,
        new_chunks: &mut Vec<(u64, Vec<u8>)>,
    ) -> Result<(Vec<Op>, Vec<ListInsert>), String> {
        for dep in change.deps() {
            if !batch_hashes.contains(dep)
                && !message_hashes.contains(dep)
                && !self.known.contains(dep)
            {
                return Err(format!(
                    "it depends on change {}, which the server does not have (send changes in order)",
                    short_hash(dep)
                ));
            }
        }
        let actor_bytes = change.actor_id().to_bytes().to_vec();
        let actor: [u8; 16] = actor_bytes
            .as_slice()
            .try_into()
            .map_err(|_| format!("its actor id has {} bytes, not 16", actor_bytes.len()))?;
        if let Some(owner) = self.actor_users.get(&actor)
            && owner != user
        {
            return Err(format!(
                "actor {} writes for {}, not for {user}",
                ActorId(actor),
                if owner.is_empty() {
                    "the system"
                } else {
                    owner
                }
            ));
        }
        let last = seqs
            .get(&actor_bytes)
            .or(self.actor_seq.get(&actor_bytes))
            .copied()
            .unwrap_or(0);
        if change.seq() != last + 1 {
            return Err(format!(
                "it is change {} of actor {}, but the next is {} (two clients with one actor?)",
                change.seq(),
                ActorId(actor),
                last + 1
            ));
        }
        let inserts = list_inserts(change, &self.list_obj)?;
        let mut ops: Vec<Op> = Vec::with_capacity(inserts.len());
        for (j, ins) in inserts.iter().enumerate() {
            let Some(chunk) = &ins.chunk else {
                // A new chunk of the op list.
                new_chunks.push((ins.counter, actor_bytes.clone()));
                continue;
            };
            let key = (chunk.0, chunk.1.to_bytes().to_vec());
            if !self.chunks.contains(&key) && !new_chunks.contains(&key) {
                return Err(format!("automerge op {j} writes outside the op list"));
            }
            let Some(op) = &ins.op else {
                return Err(format!("automerge op {j} does not insert bytes"));
            };
            if op.id.actor.0 != actor {
                return Err(format!(
                    "op {} claims another actor than its change's {}",
                    op.id,
                    ActorId(actor)
                ));
            }
            if op.author != user {
                return Err(format!(
                    "op {} is authored by {:?}, but this connection is {user:?}",
                    op.id, op.author
                ));
            }
            if self.op_ids.contains(&op.id) || !ids_in_message.insert(op.id) {
                return Err(format!("op id {} is already in the log", op.id));
            }
            if matches!(op.body, OpBody::SetHead { .. } | OpBody::SetModel { .. })
                && role != Role::Owner
            {
                return Err(format!(
                    "op {}: only the session's owner sets the head or the model",
                    op.id
                ));
            }
            if let Some(admission) = &self.inner.admission {
                admission(op).map_err(|e| format!("op {}: {e}", op.id))?;
            }
            ops.push(op.clone());
        }
        if ops.is_empty() {
            return Err("it carries no ops".into());
        }
        seqs.insert(actor_bytes, change.seq());
        Ok((ops, inserts))
    }
}

/// The fold's reference rules for the new ops, at the positions automerge gave them in the list.
fn check_positions(ops: &[Op], new_ops: &[Op]) -> Result<(), String> {
    let wanted: HashSet<OpId> = new_ops.iter().map(|o| o.id).collect();
    let mut positions = Vec::with_capacity(wanted.len());
    for (i, op) in ops.iter().enumerate().rev() {
        if wanted.contains(&op.id) {
            positions.push(i);
            if positions.len() == wanted.len() {
                break;
            }
        }
    }
    positions.sort_unstable();
    for i in positions {
        let op = &ops[i];
        let mut want = admit::references(op);
        want.sort_unstable();
        want.dedup();
        // An op references a few others, often far back: comparing each earlier id with a short
        // sorted list is cheaper than hashing it.
        let mut found: Vec<(OpId, &Op)> = Vec::with_capacity(want.len());
        if !want.is_empty() {
            for earlier in ops[..i].iter().rev() {
                if want.binary_search(&earlier.id).is_ok() {
                    found.push((earlier.id, earlier));
                    if found.len() == want.len() {
                        break;
                    }
                }
            }
        }
        admit::check_op(op, |id| {
            found.iter().find(|(f, _)| f == id).map(|(_, o)| *o)
        })
        .map_err(|e| e.to_string())?;
    }
    Ok(())
}

fn short_hash(h: &ChangeHash) -> String {
    h.0[..4].iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_counts_each_duration_in_its_bucket_and_reads_quantiles_off_the_edges() {
        let h = Histogram::default();
        assert_eq!(h.quantile_edge_us(0.5), None);
        for us in [50, 100, 101, 4_000, 4_000, 1_000_000] {
            h.record(Duration::from_micros(us));
        }
        let c = h.counts();
        assert_eq!((c[0], c[1], c[5], c[11]), (2, 1, 2, 1));
        assert_eq!(h.n(), 6);
        assert_eq!(h.max_us(), 1_000_000);
        assert_eq!(h.sum_us(), 50 + 100 + 101 + 8_000 + 1_000_000);
        // Three of six within 200 µs (the second bucket's edge), five within 5 ms.
        assert_eq!(h.quantile_edge_us(0.5), Some(200));
        assert_eq!(h.quantile_edge_us(0.8), Some(5_000));
        assert_eq!(h.quantile_edge_us(0.99), None);
    }
}

//! Live-collaboration test support: an in-process relay over a real SQLite file and real sockets on
//! 127.0.0.1 (restartable on the same port), sessions and tokens, clients, and the convergence check
//! against the database.

use crate::sessions::{context, mesh_hash, world};
use anyhow::{Context as _, Result, bail};
use hairbrush_app::store_log::SqliteLog;
use hairbrush_core::glam::Vec3;
use hairbrush_core::session::{ActorId, Folder, Op, OpBody, OpMaker, ReplayMode};
use hairbrush_storage::{Role, Store};
use hairbrush_sync::SessionDoc;
use hairbrush_sync::client::{Client, ClientConfig};
use hairbrush_sync::persist::LogStore;
use hairbrush_sync::relay::{Relay, RelayConfig};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// A relay running on its own runtime; dropping it is a crash (tasks stop, sockets close, nothing
/// is flushed that was not already durable).
pub struct Server {
    rt: Option<tokio::runtime::Runtime>,
    /// Where it listens.
    pub addr: SocketAddr,
}

impl Server {
    /// Starts a relay on `addr` (port 0: any free port) over the database at `db`.
    pub fn start(db: &Path, addr: Option<SocketAddr>, cfg: RelayConfig) -> Result<Self> {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()?;
        let db = db.to_path_buf();
        // On a thread of its own, so that tests running inside a runtime can start one too.
        let (rt, addr) = std::thread::spawn(move || {
            let addr = rt.block_on(async move {
                let store = Store::open(&db).await?;
                let want = addr.unwrap_or_else(|| SocketAddr::from(([127, 0, 0, 1], 0)));
                let mut tries = 0;
                let listener = loop {
                    match tokio::net::TcpListener::bind(want).await {
                        Ok(l) => break l,
                        // The port of a crashed relay may take a moment to be free again.
                        Err(_) if tries < 100 => {
                            tries += 1;
                            tokio::time::sleep(Duration::from_millis(20)).await;
                        }
                        Err(e) => return Err(anyhow::Error::from(e).context("binding the relay")),
                    }
                };
                let addr = listener.local_addr()?;
                let relay = Relay::new(SqliteLog(store), cfg, None);
                tokio::spawn(async move { relay.serve(listener).await });
                Ok::<_, anyhow::Error>(addr)
            });
            (rt, addr)
        })
        .join()
        .map_err(|_| anyhow::anyhow!("the relay thread panicked"))?;
        Ok(Self {
            rt: Some(rt),
            addr: addr?,
        })
    }

    /// Stops abruptly, as a crash would.
    pub fn crash(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        if let Some(rt) = self.rt.take() {
            // Dropping a runtime must happen outside any runtime.
            let _ =
                std::thread::spawn(move || rt.shutdown_timeout(Duration::from_millis(100))).join();
        }
    }

    /// `ws://ADDR/SESSION`.
    pub fn url(&self, session: &str) -> String {
        format!("ws://{}/{session}", self.addr)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.stop();
    }
}

/// A fresh directory under the system temp dir.
pub fn temp_dir(name: &str) -> Result<PathBuf> {
    let dir = std::env::temp_dir().join(format!("hairbrush-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    Ok(dir)
}

/// Creates a session (genesis, head and model recorded by the system actor) and tokens for
/// `users` (name, role); returns the session id and the tokens in order.
pub async fn create_session(db: &Path, users: &[(&str, Role)]) -> Result<(String, Vec<String>)> {
    let store = Store::open(db).await?;
    let info = store.create_session("collab test").await?;
    let system = ActorId::for_name("hairbrush");
    let mut doc = SessionDoc::new(&info.id, system)?;
    let genesis = doc.all_changes();
    let mut maker = OpMaker::new(system);
    let setup = [
        maker.op(
            "hairbrush",
            0,
            OpBody::SetHead {
                head: "hm08".into(),
            },
        ),
        maker.op(
            "hairbrush",
            0,
            OpBody::SetModel {
                database: world().digest.clone(),
                classifier: "baseline".into(),
            },
        ),
    ];
    let change = doc.append(&setup)?;
    let mut batch: Vec<(&[u8], i64)> = genesis.iter().map(|g| (g.as_slice(), 0)).collect();
    batch.push((&change, 2));
    store.append_changes(&info.id, &batch).await?;
    let mut tokens = Vec::new();
    for (user, role) in users {
        tokens.push(store.issue_token(&info.id, user, *role).await?);
    }
    store.close().await;
    Ok((info.id, tokens))
}

/// A fresh database holding one session for `users`, and a relay serving it.
pub struct Room {
    /// The database file.
    pub db: PathBuf,
    /// The session id.
    pub session: String,
    /// The users' tokens, in order.
    pub tokens: Vec<String>,
    /// The relay.
    pub server: Server,
}

impl Room {
    /// A room in a fresh directory named after `name`, served with `cfg`.
    pub async fn open(name: &str, users: &[(&str, Role)], cfg: RelayConfig) -> Result<Self> {
        let db = temp_dir(name)?.join("r.sqlite");
        let (session, tokens) = create_session(&db, users).await?;
        let server = Server::start(&db, None, cfg)?;
        Ok(Self {
            db,
            session,
            tokens,
            server,
        })
    }

    /// The session's URL.
    pub fn url(&self) -> String {
        self.server.url(&self.session)
    }
}

/// Serves `relay` on a free port of 127.0.0.1 on the current runtime (for a relay over a store of
/// the test's own); returns the session's URL.
pub async fn serve_on_loopback<S: LogStore>(relay: &Relay<S>, session: &str) -> Result<String> {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let url = format!("ws://{}/{session}", listener.local_addr()?);
    let server = relay.clone();
    tokio::spawn(async move { server.serve(listener).await });
    Ok(url)
}

/// A short free guide stroke over the crown, `x` along +x (tests tell strokes apart by it).
pub fn guide_at(x: f32) -> OpBody {
    OpBody::free_guide(vec![Vec3::new(x, 8.4, 0.6), Vec3::new(x + 0.05, 8.0, 0.8)])
}

/// A client with test-friendly timings.
pub fn client(url: &str, token: &str, actor: ActorId) -> Result<Client> {
    let mut cfg = ClientConfig::new(url, token, actor);
    cfg.reconnect_timeout = Duration::from_secs(20);
    cfg.ping_every = Duration::from_secs(2);
    cfg.read_timeout = Duration::from_secs(10);
    Ok(Client::connect(cfg, None)?)
}

/// Folds ops (trusting accepted geometry, as live replicas do) and hashes the mesh.
pub fn fold_hash(ops: &[Op]) -> Result<String> {
    let folder = Folder::fold(context(ReplayMode::TrustLog), ops)?;
    mesh_hash(&folder)
}

/// The session as the database holds it: its ops.
pub async fn stored_ops(db: &Path, session: &str) -> Result<Vec<Op>> {
    let store = Store::open(db).await?;
    let loaded = hairbrush_sync::persist::load_session(
        &SqliteLog(store.clone()),
        session,
        ActorId::for_name("checker"),
    )
    .await
    .with_context(|| format!("loading {session} from {}", db.display()))?;
    store.close().await;
    Ok(loaded.doc.ops().to_vec())
}

/// Checks that every client holds the database's op list and mesh; returns the hash.
pub async fn check_converged(db: &Path, session: &str, clients: &[&Client]) -> Result<String> {
    let stored = stored_ops(db, session).await?;
    let expected = fold_hash(&stored)?;
    for (k, c) in clients.iter().enumerate() {
        let ops = c.state().doc.ops().to_vec();
        if ops.len() != stored.len() {
            bail!(
                "client {k} holds {} ops, the database {}",
                ops.len(),
                stored.len()
            );
        }
        if let Some(i) = (0..ops.len()).find(|&i| ops[i].id != stored[i].id) {
            bail!(
                "client {k} differs from the database at op {i}: {} vs {}",
                ops[i].id,
                stored[i].id
            );
        }
        let hash = fold_hash(&ops)?;
        if hash != expected {
            bail!("client {k} folds to {hash}, the database to {expected}");
        }
    }
    Ok(expected)
}

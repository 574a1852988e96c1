//! Live collaboration commands: `serve` (the relay), `token issue|revoke`, `client` (a headless
//! replica that plays a user's part of a script), `loadtest` and `loadtest-verify`.

use crate::context::World;
use crate::session_cmd::{classifier, create_session, now_ms};
use anyhow::{Context as _, Result, bail};
use clap::{Args, Subcommand};
use hairbrush_core::rng::SplitMix64;
use hairbrush_core::session::random::{Mix, random_action};
use hairbrush_core::session::{
    ActorId, FoldContext, Folder, Op, OpBody, OpId, OpMaker, ReplayMode, Script,
};
use hairbrush_core::suggest::{Engine, NearestStripBaseline, SuggestConfig};
use hairbrush_storage::{Role, Store};
use hairbrush_sync::client::{Client, ClientConfig, ClientEvent, Observer};
use hairbrush_sync::relay::{Relay, RelayConfig};
use serde_json::json;
use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Arguments of `serve`.
#[derive(Debug, Args)]
pub struct ServeArgs {
    /// The SQLite database (created if missing).
    #[arg(long)]
    pub db: PathBuf,
    /// Address to listen on, ADDR:PORT (port 0 picks a free one).
    #[arg(long, default_value = "127.0.0.1:7878")]
    pub listen: String,
    /// Seconds a silent connection stays open.
    #[arg(long, default_value_t = 60)]
    pub idle_timeout: u64,
    /// Messages queued for one client before it is dropped as too slow.
    #[arg(long, default_value_t = 1024)]
    pub send_queue: usize,
    /// Sustained messages per second one connection may send.
    #[arg(long, default_value_t = 200.0)]
    pub rate: f64,
    /// Worker threads (0: one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Every this many seconds, one JSON line of the relay's counters and latency histograms on
    /// stderr (0: never).
    #[arg(long, default_value_t = 0.0)]
    pub stats_every: f64,
}

/// `token` commands.
#[derive(Debug, Subcommand)]
pub enum TokenAction {
    /// Issues a token for a user of a session; prints it as the last line.
    Issue {
        /// The SQLite database.
        #[arg(long)]
        db: PathBuf,
        /// Session id.
        #[arg(long)]
        session: String,
        /// User name.
        #[arg(long)]
        user: String,
        /// owner, editor or viewer.
        #[arg(long, value_parser = ["owner", "editor", "viewer"])]
        role: String,
    },
    /// Revokes a token: connections with it are refused from now on.
    Revoke {
        /// The SQLite database.
        #[arg(long)]
        db: PathBuf,
        /// The token.
        #[arg(long)]
        token: String,
    },
}

/// Arguments of `client`.
#[derive(Debug, Args)]
pub struct ClientArgs {
    /// ws://ADDR:PORT/SESSION_ID
    #[arg(long)]
    pub url: String,
    /// The token.
    #[arg(long)]
    pub token: String,
    /// The user whose steps of the script to play (with --script).
    #[arg(long)]
    pub user: Option<String>,
    /// A session script (the format of `session run-script`).
    #[arg(long)]
    pub script: Option<PathBuf>,
    /// Wait until the session was quiet this many ms before reporting.
    #[arg(long, default_value_t = 1000)]
    pub settle: u64,
    /// First wait until the replica holds at least this many ops (for a session whose final size
    /// is known, as in tests: a quiet period alone cannot tell a finished peer from a slow one).
    #[arg(long, default_value_t = 0)]
    pub min_ops: usize,
    /// Give up after this many seconds.
    #[arg(long, default_value_t = 120)]
    pub timeout: u64,
    /// Classifier for accepts: network or baseline.
    #[arg(long, default_value = "baseline", value_parser = ["network", "baseline"])]
    pub classifier: String,
    /// Also write the replica's automerge document here (a supervisor's copy of the whole session:
    /// `session import` it, then `replay`).
    #[arg(long)]
    pub save: Option<PathBuf>,
    /// Print one JSON line.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `loadtest`.
#[derive(Debug, Args)]
pub struct LoadtestArgs {
    /// The server's SQLite database (sessions and tokens are created through it).
    #[arg(long)]
    pub db: PathBuf,
    /// ws://ADDR:PORT of the relay.
    #[arg(long)]
    pub url: String,
    /// Sessions.
    #[arg(long, default_value_t = 50)]
    pub sessions: usize,
    /// Editor clients per session.
    #[arg(long, default_value_t = 8)]
    pub clients: usize,
    /// Ops per second each client sends.
    #[arg(long, default_value_t = 10.0)]
    pub rate: f64,
    /// Seconds of sending.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Seed of the op mix.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Clients per session that keep a full replica (apply everything, fold their state, make
    /// accepts); latency is measured at them. The others send the same kinds of ops and receive
    /// every forwarded change without applying it, so the server's work is the same while the load
    /// generator fits on the machine. Default: all clients are replicas.
    #[arg(long)]
    pub replicas: Option<usize>,
    /// Process id of the server, to report its CPU time and memory.
    #[arg(long)]
    pub server_pid: Option<u32>,
    /// Also write the report here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print one JSON line.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `loadtest-verify`.
#[derive(Debug, Args)]
pub struct LoadtestVerifyArgs {
    /// The server's SQLite database.
    #[arg(long)]
    pub db: PathBuf,
    /// The report `loadtest` printed.
    #[arg(long)]
    pub report: PathBuf,
    /// Print one JSON line.
    #[arg(long)]
    pub json: bool,
}

fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")
}

/// `hairbrush serve`.
pub fn serve(args: &ServeArgs) -> Result<()> {
    let rt = match args.threads {
        0 => runtime()?,
        1 => tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .context("starting the async runtime")?,
        n => tokio::runtime::Builder::new_multi_thread()
            .worker_threads(n)
            .enable_all()
            .build()
            .context("starting the async runtime")?,
    };
    let stats_every = match args.stats_every {
        0.0 => None,
        s => Some(
            Duration::try_from_secs_f64(s)
                .ok()
                .filter(|d| !d.is_zero())
                .with_context(|| format!("--stats-every {s}: give seconds above 0 (0: never)"))?,
        ),
    };
    rt.block_on(async {
        let store = Store::open(&args.db).await?;
        let listener = tokio::net::TcpListener::bind(&args.listen)
            .await
            .with_context(|| format!("listening on {}", args.listen))?;
        let addr = listener.local_addr()?;
        let cfg = RelayConfig {
            idle_timeout: Duration::from_secs(args.idle_timeout.max(1)),
            send_queue: args.send_queue.max(8),
            rate_messages: args.rate.max(1.0),
            burst_messages: 2.0 * args.rate.max(1.0),
            ..RelayConfig::default()
        };
        let relay = Relay::new(crate::store_log::SqliteLog(store), cfg, None);
        println!("listening on ws://{addr}");
        use std::io::Write as _;
        let _ = std::io::stdout().flush();
        if let Some(every) = stats_every {
            let relay = relay.clone();
            tokio::spawn(async move {
                let mut tick = tokio::time::interval(every);
                tick.tick().await;
                loop {
                    tick.tick().await;
                    eprintln!("{}", relay_stats_json(relay.stats()));
                }
            });
        }
        tokio::select! {
            r = relay.serve(listener) => r.context("accepting connections"),
            _ = tokio::signal::ctrl_c() => Ok(()),
        }
    })
}

/// The relay's counters and histograms as one JSON object (`serve --stats-every`).
pub fn relay_stats_json(stats: &hairbrush_sync::relay::RelayStats) -> serde_json::Value {
    use hairbrush_sync::relay::{HISTOGRAM_EDGES_US, Histogram};
    use std::sync::atomic::Ordering::Relaxed;
    let histogram = |h: &Histogram| {
        let mut buckets = serde_json::Map::new();
        for (k, c) in h.counts().iter().enumerate() {
            let name = match HISTOGRAM_EDGES_US.get(k) {
                Some(e) => format!("le{e}"),
                None => "over".to_string(),
            };
            buckets.insert(name, json!(c));
        }
        json!({"n": h.n(), "sum_us": h.sum_us(), "max_us": h.max_us(),
            "p50_le_us": h.quantile_edge_us(0.5), "p99_le_us": h.quantile_edge_us(0.99),
            "buckets_us": buckets})
    };
    json!({
        "connections": stats.connections.load(Relaxed),
        "refused_handshakes": stats.refused_handshakes.load(Relaxed),
        "changes_stored": stats.changes_stored.load(Relaxed),
        "changes_refused": stats.changes_refused.load(Relaxed),
        "slow_peers": stats.slow_peers.load(Relaxed),
        "room_reloads": stats.room_reloads.load(Relaxed),
        "residence": histogram(&stats.residence),
        "commit": histogram(&stats.commit),
        "write_wait": histogram(&stats.write_wait),
    })
}

/// `hairbrush token …`.
pub fn token(action: &TokenAction) -> Result<()> {
    let rt = runtime()?;
    rt.block_on(async {
        match action {
            TokenAction::Issue {
                db,
                session,
                user,
                role,
            } => {
                if user.is_empty() || user == "hairbrush" || user.len() > 64 {
                    bail!("user names are 1–64 characters and not \"hairbrush\" (reserved)");
                }
                let store = Store::open(db).await?;
                let role = Role::parse(role)?;
                let token = store.issue_token(session, user, role).await?;
                eprintln!("token for {user} ({}) on session {session}:", role.as_str());
                println!("{token}");
            }
            TokenAction::Revoke { db, token } => {
                let store = Store::open(db).await?;
                store.revoke_token(token).await?;
                println!("revoked");
            }
        }
        Ok(())
    })
}

fn fold_ctx<'a>(engine: &'a Engine<'a>, digest: &'a str) -> FoldContext<'a> {
    FoldContext {
        engine,
        database: digest,
        mode: ReplayMode::TrustLog,
    }
}

/// `hairbrush client`.
pub fn client(args: &ClientArgs) -> Result<()> {
    let script = match &args.script {
        Some(p) => {
            let bytes = std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
            Some(Script::from_json(&bytes).with_context(|| format!("parsing {}", p.display()))?)
        }
        None => None,
    };
    let user = match (&script, &args.user) {
        (Some(s), Some(u)) => {
            if !s.users.contains(u) {
                bail!("user {u} is not among the script's users {:?}", s.users);
            }
            Some(u.clone())
        }
        (Some(_), None) => bail!("--script needs --user: whose steps to play"),
        (None, u) => u.clone(),
    };
    let world = World::load(hairbrush_core::db::DEFAULT_SEED)?;
    let classifier = classifier(&args.classifier)?;
    let rt = runtime()?;
    let part = match (&script, &user) {
        (Some(s), Some(u)) => Some((s, u.as_str())),
        _ => None,
    };
    let summary = rt.block_on(play_part(
        &world,
        &args.url,
        &args.token,
        user.as_deref(),
        part,
        classifier.as_ref(),
        Duration::from_millis(args.settle),
        args.min_ops,
        Duration::from_secs(args.timeout),
        args.save.as_deref(),
    ))?;
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    }
    Ok(())
}

/// One replica's part of a session: connect, catch up, play `part` (a script and the user whose
/// steps to play) if given, wait until the replica holds `min_ops` ops and the session was quiet
/// for `settle`, fold. Returns the
/// `client` command's summary (`n_ops`, `mesh_hash`, `played`, `n_strips`, `role`, `reconnects`).
#[allow(clippy::too_many_arguments)]
pub async fn play_part(
    world: &World,
    url: &str,
    token: &str,
    user: Option<&str>,
    part: Option<(&Script, &str)>,
    classifier: &dyn hairbrush_core::suggest::StyleClassifier,
    settle: Duration,
    min_ops: usize,
    timeout: Duration,
    save: Option<&std::path::Path>,
) -> Result<serde_json::Value> {
    let actor = match user {
        Some(u) => crate::session_cmd::actor_for_user(u),
        None => ActorId::for_name(&format!("observer:{}:{}", std::process::id(), now_ms())),
    };
    let client = Client::connect(ClientConfig::new(url, token, actor), None)?;
    client
        .wait_caught_up(timeout)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let engine = world.engine(SuggestConfig::default());
    let digest = world.digest().to_string();
    let mut played = 0usize;
    if let Some((script, user)) = part {
        let ops: Vec<Op> = client.state().doc.ops().to_vec();
        let mut folder = Folder::fold(fold_ctx(&engine, &digest), &ops)?;
        let mut maker = OpMaker::resume(actor, &ops);
        for (i, step) in script.ops.iter().enumerate() {
            if step.user != user {
                continue;
            }
            let ops: Vec<Op> = client.state().doc.ops().to_vec();
            folder.update(&ops)?;
            let body = step
                .action
                .make(&folder, classifier, user)
                .with_context(|| format!("script step {i}"))?;
            let op = maker.op(user, now_ms(), body);
            client
                .submit(std::slice::from_ref(&op))
                .map_err(|e| anyhow::anyhow!("script step {i}: {e}"))?;
            played += 1;
        }
    }
    let waiting = Instant::now();
    loop {
        let held = client.state().doc.ops().len();
        if held >= min_ops {
            break;
        }
        if waiting.elapsed() > timeout {
            bail!(
                "the replica holds {held} ops after {timeout:?}, fewer than the {min_ops} expected"
            );
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    client
        .wait_quiet(settle, timeout)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let (ops, reconnects, role) = {
        let mut st = client.state();
        if let Some(f) = &st.fatal {
            bail!("{f}");
        }
        if let Some(path) = save {
            std::fs::write(path, st.doc.save())
                .with_context(|| format!("writing {}", path.display()))?;
        }
        (
            st.doc.ops().to_vec(),
            st.reconnects.saturating_sub(1),
            st.role.clone(),
        )
    };
    client.close().await;
    let folder = Folder::fold(fold_ctx(&engine, &digest), &ops)?;
    let mesh = folder.scene().mesh(engine.config.n_cross)?;
    Ok(json!({
        "n_ops": ops.len(),
        "mesh_hash": mesh.digest_hex(),
        "played": played,
        "n_strips": folder.scene().strips.len(),
        "role": role,
        "reconnects": reconnects,
    }))
}

/// The op id as the load test reports it: `SESSION:ACTOR(32 hex):SEQ`.
pub fn op_key(session: &str, id: &OpId) -> String {
    let actor: String = id.actor.0.iter().map(|b| format!("{b:02x}")).collect();
    format!("{session}:{actor}:{}", id.seq)
}

/// The p99 of the ops sent in each second of the window (a spike shows where it happened).
fn latency_by_second(timed: &[(Instant, f64)], t0: Instant) -> Vec<f64> {
    let mut per: Vec<Vec<f64>> = Vec::new();
    for (sent, ms) in timed {
        let k = sent.saturating_duration_since(t0).as_secs() as usize;
        if per.len() <= k {
            per.resize_with(k + 1, Vec::new);
        }
        per[k].push(*ms);
    }
    per.into_iter()
        .map(|mut v| {
            v.sort_by(f64::total_cmp);
            (percentile(&v, 0.99) * 10.0).round() / 10.0
        })
        .collect()
}

/// A hiccup meter (after jHiccup): a thread of its own that sleeps 1 ms at a time and records, for
/// each second since it started, the longest it overslept. A pause that stops every process (the
/// virtual machine descheduled, the cores saturated) shows up here as well as in the latencies, so a
/// slow second can be told from the relay's own doing.
struct HiccupMeter {
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<Vec<f64>>,
}

impl HiccupMeter {
    fn start() -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            let t0 = Instant::now();
            let mut worst: Vec<f64> = Vec::new();
            while !flag.load(Ordering::Relaxed) {
                let before = Instant::now();
                std::thread::sleep(Duration::from_millis(1));
                let over = before.elapsed().as_secs_f64() * 1e3 - 1.0;
                let k = before.saturating_duration_since(t0).as_secs() as usize;
                if worst.len() <= k {
                    worst.resize(k + 1, 0.0);
                }
                worst[k] = worst[k].max((over * 10.0).round() / 10.0);
            }
            worst
        });
        Self { stop, thread }
    }

    /// Stops the meter: the longest oversleep of each second.
    fn finish(self) -> Vec<f64> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.join().unwrap_or_default()
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let k = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[k.min(sorted.len() - 1)]
}

/// CPU seconds and peak resident memory (MiB) of a process, from /proc.
fn proc_usage(pid: u32) -> Option<(f64, f64)> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let rest = stat.rsplit_once(") ")?.1;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks = 100.0; // USER_HZ on Linux
    let cpu = (fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?) / ticks;
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let hwm = status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.split_whitespace().next()?.parse::<f64>().ok())
        .unwrap_or(0.0);
    Some((cpu, hwm / 1024.0))
}

/// The load test's op mix: the realistic mix of the sessions issue with fewer accepts (each one is
/// a full suggestion on the client and carries its geometry).
pub fn loadtest_mix() -> Mix {
    Mix {
        guide: 45,
        manual: 14,
        accept: 1,
        deform: 14,
        delete: 6,
        undo: 13,
        redo: 7,
    }
}

/// `hairbrush loadtest`.
pub fn loadtest(args: &LoadtestArgs) -> Result<()> {
    if args.sessions == 0 || args.clients < 2 || args.rate <= 0.0 || args.seconds <= 0.0 {
        bail!("--sessions ≥ 1, --clients ≥ 2, --rate > 0 and --seconds > 0");
    }
    // One world and one engine for every simulated client, alive for the whole process.
    let world: &'static World = Box::leak(Box::new(World::load(hairbrush_core::db::DEFAULT_SEED)?));
    let engine: &'static Engine<'static> =
        Box::leak(Box::new(world.engine(SuggestConfig::default())));
    let rt = runtime()?;
    let report = rt.block_on(run_loadtest(args, world, engine))?;
    let text = serde_json::to_string(&report)?;
    if let Some(out) = &args.out {
        std::fs::write(out, &text).with_context(|| format!("writing {}", out.display()))?;
    }
    if args.json {
        println!("{text}");
    } else {
        let mut shown = report.clone();
        if let Some(o) = shown.as_object_mut() {
            o.remove("acked_ops");
        }
        println!("{}", serde_json::to_string_pretty(&shown)?);
    }
    Ok(())
}

struct Latencies {
    sent: HashMap<OpId, Instant>,
    /// (when the op was sent, its visible latency in ms).
    samples: Vec<(Instant, f64)>,
}

async fn run_loadtest(
    args: &LoadtestArgs,
    world: &'static World,
    engine: &'static Engine<'static>,
) -> Result<serde_json::Value> {
    let store = Store::open(&args.db).await?;
    let base = args.url.trim_end_matches('/').to_string();
    let mut sessions = Vec::new();
    for s in 0..args.sessions {
        let id = create_session(&store, world, "baseline", &format!("loadtest {s}")).await?;
        let mut tokens = Vec::new();
        for c in 0..args.clients {
            tokens.push(
                store
                    .issue_token(&id, &format!("u{c}"), Role::Editor)
                    .await?,
            );
        }
        sessions.push((id, tokens));
    }
    store.close().await;
    let server_before = args.server_pid.and_then(proc_usage);
    let me_before = proc_usage(std::process::id());
    let lat = Arc::new(Mutex::new(Latencies {
        sent: HashMap::new(),
        samples: Vec::new(),
    }));
    let replicas = args.replicas.unwrap_or(args.clients).clamp(1, args.clients);
    let mut clients = Vec::new();
    for (s, (id, tokens)) in sessions.iter().enumerate() {
        for (c, token) in tokens.iter().enumerate() {
            let actor = ActorId::for_name(&format!("loadtest:{}:{id}:{c}", args.seed));
            let l = lat.clone();
            let observer: Observer = Arc::new(move |e: &ClientEvent<'_>| {
                if let ClientEvent::Received(ids) = e {
                    let now = Instant::now();
                    if let Ok(mut l) = l.lock() {
                        for id in *ids {
                            if let Some(t) = l.sent.get(id).copied() {
                                l.samples
                                    .push((t, now.duration_since(t).as_secs_f64() * 1e3));
                            }
                        }
                    }
                }
            });
            let mut cfg = ClientConfig::new(format!("{base}/{id}"), token.clone(), actor);
            cfg.reconnect_timeout = Duration::from_secs(60);
            cfg.apply_remote = c < replicas;
            let client = Client::connect(cfg, Some(observer))?;
            clients.push((s, c, id.clone(), actor, client));
        }
    }
    for (_, _, _, _, client) in &clients {
        client
            .wait_caught_up(Duration::from_secs(60))
            .await
            .map_err(|e| anyhow::anyhow!("joining: {e}"))?;
    }
    // Every client first makes its ops (the full replicas fold their own, suggestions included:
    // an editor's own work, done on its own machine in real use), then all start sending at once,
    // so that the timed window holds the network, relay and replica work only.
    let start = Arc::new(tokio::sync::Barrier::new(clients.len() + 1));
    let mut tasks = Vec::new();
    for (s, c, _, actor, client) in &clients {
        let (client, actor, lat, start) = (client.clone(), *actor, lat.clone(), start.clone());
        let seed = args.seed ^ ((*s as u64) << 32) ^ (*c as u64) ^ 0x9e37_79b9_7f4a_7c15;
        let (rate, seconds, user) = (args.rate, args.seconds, format!("u{c}"));
        let replica = *c < replicas;
        tasks.push(tokio::spawn(async move {
            let made = tokio::task::block_in_place(|| {
                let pace = Pace::new(rate, seconds, seed);
                // A panic here would leave the barrier one short and every other client waiting
                // for ever: it becomes this client's error instead.
                std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    if replica {
                        Ok(make_load(&client, actor, world, engine, seed, &pace, &user))
                    } else {
                        make_light(&client, actor, world, seed, &pace, &user)
                    }
                }))
                .unwrap_or_else(|p| {
                    Err(format!(
                        "client {user} failed making its ops: {}",
                        p.downcast_ref::<&str>()
                            .map(|s| s.to_string())
                            .or_else(|| p.downcast_ref::<String>().cloned())
                            .unwrap_or_else(|| "panic".into())
                    ))
                })
            });
            // Every client reaches the barrier, even one that failed, or the others would wait.
            start.wait().await;
            send_load(&client, &lat, made?, Pace::new(rate, seconds, seed)).await
        }));
    }
    start.wait().await;
    eprintln!(
        "loadtest: {} clients joined; sending for {} s",
        clients.len(),
        args.seconds
    );
    let me_at_start = proc_usage(std::process::id());
    let hiccups = HiccupMeter::start();
    let t0 = Instant::now();
    let mut sent = 0usize;
    let mut errors = Vec::new();
    for t in tasks {
        match t.await {
            Ok(Ok(n)) => sent += n,
            Ok(Err(e)) => errors.push(e),
            Err(e) => errors.push(e.to_string()),
        }
    }
    let send_s = t0.elapsed().as_secs_f64();
    // Everything sent must be acknowledged and delivered: wait for it.
    for (_, _, _, _, client) in &clients {
        if let Err(e) = client
            .wait_quiet(Duration::from_millis(500), Duration::from_secs(120))
            .await
        {
            errors.push(e);
        }
    }
    let mut acked_ops = Vec::new();
    let mut reconnects = 0u64;
    let mut per_session: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    let mut expected = 0usize;
    for (_, c, id, _, client) in &clients {
        let st = client.state();
        acked_ops.extend(st.acked_ops.iter().map(|o| op_key(id, o)));
        expected += st.acked_ops.len() * (replicas - usize::from(*c < replicas));
        reconnects += st.reconnects.saturating_sub(1);
        per_session
            .entry(id.clone())
            .or_default()
            .push(st.doc.ops().len());
        if let Some(f) = &st.fatal {
            errors.push(f.clone());
        }
    }
    for (_, _, _, _, client) in &clients {
        client.close().await;
    }
    // Full replicas of one session must hold the same ops.
    let diverged = per_session
        .values()
        .filter(|v| v[..replicas].iter().any(|n| *n != v[0]))
        .count();
    let hiccup_by_second = hiccups.finish();
    let timed = lat.lock().map(|l| l.samples.clone()).unwrap_or_default();
    let by_second = latency_by_second(&timed, t0);
    let mut samples: Vec<f64> = timed.iter().map(|s| s.1).collect();
    samples.sort_by(f64::total_cmp);
    let server_after = args.server_pid.and_then(proc_usage);
    let me_after = proc_usage(std::process::id());
    let expected_deliveries: usize = expected;
    errors.sort();
    errors.dedup();
    // How many deliveries took at most 5, 10, 20, 50, 100, 200 ms, and longer.
    let edges = [5.0, 10.0, 20.0, 50.0, 100.0, 200.0];
    let mut counts = [0usize; 7];
    for v in &samples {
        counts[edges.iter().position(|e| v <= e).unwrap_or(6)] += 1;
    }
    let histogram = json!({"le5": counts[0], "le10": counts[1], "le20": counts[2],
        "le50": counts[3], "le100": counts[4], "le200": counts[5], "over200": counts[6]});
    Ok(json!({
        "sent": sent,
        "acked": acked_ops.len(),
        "p50_ms": percentile(&samples, 0.5),
        "p99_ms": percentile(&samples, 0.99),
        "max_ms": samples.last().copied().unwrap_or(0.0),
        "latency_histogram_ms": histogram,
        "deliveries": samples.len(),
        "p99_ms_by_second": by_second,
        "max_hiccup_ms": hiccup_by_second.iter().copied().fold(0.0, f64::max),
        "hiccup_ms_by_second": hiccup_by_second,
        "expected_deliveries": expected_deliveries,
        "reconnects": reconnects,
        "sessions": args.sessions,
        "clients": args.clients,
        "replicas": replicas,
        "rate": args.rate,
        "seconds": args.seconds,
        "send_seconds": send_s,
        "diverged_sessions": diverged,
        "errors": errors.iter().take(20).collect::<Vec<_>>(),
        "server_cpu_s": match (server_before, server_after) {
            (Some(a), Some(b)) => json!(b.0 - a.0),
            _ => json!(null),
        },
        "server_peak_rss_mib": server_after.map(|u| u.1),
        "loadtest_cpu_s": match (me_before, me_after) {
            (Some(a), Some(b)) => json!(b.0 - a.0),
            _ => json!(null),
        },
        "loadtest_sending_cpu_s": match (me_at_start, me_after) {
            (Some(a), Some(b)) => json!(b.0 - a.0),
            _ => json!(null),
        },
        "acked_ops": acked_ops,
    }))
}

/// A load-test client's clock: `rate` slots a second for `seconds`, the phase spread over one period
/// by the seed so that clients do not send in lockstep.
struct Pace {
    start: Instant,
    period: Duration,
    k: usize,
    n: usize,
}

impl Pace {
    fn new(rate: f64, seconds: f64, seed: u64) -> Self {
        let period = Duration::from_secs_f64(1.0 / rate);
        Self {
            start: Instant::now() + period.mul_f64(f64::from((seed % 1000) as u32) / 1000.0),
            period,
            k: 0,
            n: (rate * seconds).round() as usize,
        }
    }

    /// Waits for the next slot; `false` once all are used.
    async fn next(&mut self) -> bool {
        if self.k == self.n {
            return false;
        }
        let due = self.start + self.period.mul_f64(self.k as f64);
        self.k += 1;
        let now = Instant::now();
        if due > now {
            tokio::time::sleep(due - now).await;
        }
        true
    }
}

/// Notes when ops leave (for the latency of their arrival elsewhere).
fn note_sent(lat: &Mutex<Latencies>, ids: impl IntoIterator<Item = OpId>) {
    if let Ok(mut l) = lat.lock() {
        let now = Instant::now();
        for id in ids {
            l.sent.insert(id, now);
        }
    }
}

/// Notes when an op leaves and submits it.
fn send_timed(client: &Client, lat: &Mutex<Latencies>, op: &Op) -> Result<(), String> {
    note_sent(lat, [op.id]);
    client.submit(std::slice::from_ref(op)).map(|_| ())
}

/// One load-test client's ops, one slot per tick of its [`Pace`] (`None` where the drawn action
/// had nothing to act on): a realistic mix made against the client's own ops (folded locally, an
/// accept runs a whole suggestion), so that every op is valid whatever the others do.
#[allow(clippy::too_many_arguments)]
fn make_load(
    client: &Client,
    actor: ActorId,
    world: &World,
    engine: &Engine<'_>,
    seed: u64,
    pace: &Pace,
    user: &str,
) -> Vec<Option<Slot>> {
    let digest = world.digest().to_string();
    let mut own = Folder::new(fold_ctx(engine, &digest));
    let mut maker = OpMaker::resume(actor, client.state().doc.ops());
    let mut rng = SplitMix64::new(seed);
    let mix = loadtest_mix();
    (0..pace.n)
        .map(|_| {
            let action = random_action(&own, &world.db, &mut rng, user, &mix);
            let body = match action {
                // The local fold below builds the stroke's strips anyway: skip make's own check.
                hairbrush_core::session::Action::Stroke {
                    role,
                    brush,
                    mirror,
                    points,
                    params,
                } => OpBody::Stroke {
                    role,
                    stroke: hairbrush_core::brush::Stroke {
                        brush,
                        mirror,
                        points,
                        params,
                    },
                },
                other => other.make(&own, &NearestStripBaseline, user).ok()?,
            };
            let op = maker.op(user, now_ms(), body);
            own.push(op.clone()).ok()?;
            Some(Slot::Op(op))
        })
        .collect()
}

/// What a load-test client sends on one tick.
enum Slot {
    /// An op, made into a change when it leaves (stamped with that time).
    Op(Op),
    /// A change made ahead.
    Change(hairbrush_sync::client::Prepared),
}

/// Sends the slots of [`make_load`] or [`make_light`] on their ticks.
async fn send_load(
    client: &Client,
    lat: &Mutex<Latencies>,
    slots: Vec<Option<Slot>>,
    mut pace: Pace,
) -> Result<usize, String> {
    let mut slots = slots.into_iter();
    let mut sent = 0;
    while pace.next().await {
        match slots.next() {
            Some(Some(Slot::Op(mut op))) => {
                op.time_ms = now_ms();
                send_timed(client, lat, &op)?;
            }
            Some(Some(Slot::Change(change))) => {
                note_sent(lat, change.ops.iter().copied());
                client.send_prepared(change)?;
            }
            _ => continue,
        }
        sent += 1;
    }
    Ok(sent)
}

/// A send-only load-test client's changes, one slot per tick of its [`Pace`]: the same kinds of
/// ops without a local fold (strokes, deforms and deletes of its own manual strips, undo and redo
/// of its own ops; no accepts, which need a fold and a suggestion). A send-only client's document
/// changes only by its own hand, so its changes are made ahead ([`Client::prepare`]).
fn make_light(
    client: &Client,
    actor: ActorId,
    world: &World,
    seed: u64,
    pace: &Pace,
    user: &str,
) -> Result<Vec<Option<Slot>>, String> {
    use hairbrush_core::brush::{BrushKind, BrushParams, Stroke};
    use hairbrush_core::session::{StripId, StrokeRole};
    let radius = world.head.frame().radius;
    let mut maker = OpMaker::resume(actor, client.state().doc.ops());
    let mut rng = SplitMix64::new(seed);
    let mut manual: Vec<OpId> = Vec::new();
    let mut mine: Vec<OpId> = Vec::new();
    let mut undone: Vec<OpId> = Vec::new();
    let mut slots = Vec::with_capacity(pace.n);
    for _ in 0..pace.n {
        let pick = rng.below(100);
        let body = if pick < 46 || (pick < 73 && manual.is_empty()) {
            OpBody::Stroke {
                role: if pick < 32 {
                    StrokeRole::Guide
                } else {
                    StrokeRole::Manual
                },
                stroke: Stroke {
                    brush: if rng.below(10) == 0 {
                        BrushKind::Spin
                    } else {
                        BrushKind::Free
                    },
                    mirror: rng.below(6) == 0,
                    points: hairbrush_core::session::random::random_stroke(
                        &world.db, &mut rng, radius,
                    ),
                    params: BrushParams::default(),
                },
            }
        } else if pick < 66 {
            let strips: std::collections::BTreeSet<StripId> = (0..1 + rng.below(3))
                .map(|_| StripId {
                    op: manual[manual.len() - 1 - rng.below(manual.len().min(8))],
                    index: 0,
                })
                .collect();
            OpBody::Deform {
                strips: strips.into_iter().collect(),
                offset: hairbrush_core::glam::Vec3::new(rng.normal(), rng.normal(), rng.normal())
                    * (0.1 * radius),
                propagate: rng.below(2) == 0,
            }
        } else if pick < 73 {
            OpBody::Delete {
                strips: vec![StripId {
                    op: manual[rng.below(manual.len())],
                    index: 0,
                }],
            }
        } else if pick < 90 || undone.is_empty() {
            match mine.pop() {
                Some(target) => {
                    undone.push(target);
                    OpBody::Undo { target }
                }
                None => {
                    slots.push(None);
                    continue;
                }
            }
        } else {
            match undone.pop() {
                Some(target) => {
                    mine.push(target);
                    OpBody::Redo { target }
                }
                None => {
                    slots.push(None);
                    continue;
                }
            }
        };
        let op = maker.op(user, now_ms(), body);
        if let OpBody::Stroke {
            role: StrokeRole::Manual,
            ..
        } = op.body
        {
            manual.push(op.id);
        }
        if op.body.undo_redo_target().is_none() {
            mine.push(op.id);
        }
        slots.push(Some(Slot::Change(
            client.prepare(std::slice::from_ref(&op))?,
        )));
    }
    Ok(slots)
}

/// `hairbrush loadtest-verify`.
pub fn loadtest_verify(args: &LoadtestVerifyArgs) -> Result<()> {
    let report: serde_json::Value = serde_json::from_slice(
        &std::fs::read(&args.report)
            .with_context(|| format!("reading {}", args.report.display()))?,
    )
    .with_context(|| format!("parsing {}", args.report.display()))?;
    let acked = report
        .get("acked_ops")
        .and_then(|v| v.as_array())
        .context("the report has no acked_ops array")?;
    let mut wanted: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for v in acked {
        let s = v.as_str().context("acked_ops holds strings")?;
        let (session, op) = s.split_once(':').context("acked op is SESSION:ACTOR:SEQ")?;
        wanted
            .entry(session.to_string())
            .or_default()
            .push(op.to_string());
    }
    let rt = runtime()?;
    let (lost, checked, missing) = rt.block_on(async {
        let store = Store::open(&args.db).await?;
        let (mut lost, mut checked, mut missing) = (0usize, 0usize, Vec::new());
        for (session, ops) in &wanted {
            let loaded = crate::session_cmd::load_session(
                &store,
                session,
                crate::session_cmd::system_actor(),
            )
            .await;
            let have: std::collections::BTreeSet<String> = match &loaded {
                Ok(l) => l.doc.ops().iter().map(|o| op_key(session, &o.id)).collect(),
                Err(_) => Default::default(),
            };
            for op in ops {
                checked += 1;
                let key = format!("{session}:{op}");
                if !have.contains(&key) {
                    lost += 1;
                    if missing.len() < 20 {
                        missing.push(key);
                    }
                }
            }
        }
        Ok::<_, anyhow::Error>((lost, checked, missing))
    })?;
    let out = json!({"lost": lost, "checked": checked, "missing": missing});
    if args.json {
        println!("{}", serde_json::to_string(&out)?);
    } else {
        println!("{}", serde_json::to_string_pretty(&out)?);
    }
    if lost > 0 {
        bail!("{lost} of {checked} acknowledged ops are not in the database");
    }
    Ok(())
}

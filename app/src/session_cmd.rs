//! Sessions on the command line: `session new|run-script|export|import|list`, `replay`, and the
//! replay and storage benchmarks. Storage is SQLite (`--db FILE`); each session is an automerge
//! document whose changes are the stored log.

use crate::context::World;
use anyhow::{Context as _, Result, bail};
use clap::{Args, Subcommand};
use hairbrush_core::rng::SplitMix64;
use hairbrush_core::session::random::{Mix, random_action};
use hairbrush_core::session::{
    ActorId, FoldContext, Folder, Op, OpBody, OpMaker, ReplayMode, Script,
};
use hairbrush_core::suggest::{Engine, NearestStripBaseline, StyleClassifier, SuggestConfig};
use hairbrush_storage::Store;
use hairbrush_sync::SessionDoc;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

/// A snapshot is saved once this many ops were stored after the last one.
pub use hairbrush_sync::persist::SNAPSHOT_EVERY_OPS;

/// Changes per durable transaction when a script is played (each op is its own automerge change).
pub const APPEND_BATCH: usize = 256;

/// Largest script or document file read.
pub const MAX_FILE_BYTES: u64 = 1 << 30;

/// `session` subcommands.
#[derive(Debug, Subcommand)]
pub enum SessionAction {
    /// Create a session; prints its id as the last line.
    New {
        /// SQLite database file (created if missing).
        #[arg(long)]
        db: PathBuf,
        /// Session name.
        #[arg(long)]
        name: String,
    },
    /// Play a scripted session into a stored session.
    RunScript(RunScriptArgs),
    /// Write a session's automerge document.
    Export {
        /// SQLite database file.
        #[arg(long)]
        db: PathBuf,
        /// Session id.
        #[arg(long)]
        session: String,
        /// Output .automerge file.
        #[arg(long)]
        out: PathBuf,
    },
    /// Store a session from an automerge document; prints its id as the last line.
    Import {
        /// SQLite database file.
        #[arg(long)]
        db: PathBuf,
        /// The .automerge file.
        #[arg(long = "in")]
        input: PathBuf,
        /// Session name (default: the file name).
        #[arg(long)]
        name: Option<String>,
    },
    /// List sessions.
    List {
        /// SQLite database file.
        #[arg(long)]
        db: PathBuf,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

/// `session run-script`.
#[derive(Debug, Args)]
pub struct RunScriptArgs {
    /// SQLite database file.
    #[arg(long)]
    pub db: PathBuf,
    /// Session id.
    #[arg(long)]
    pub session: String,
    /// Script file: {"users": [..], "ops": [..]}.
    #[arg(long)]
    pub script: PathBuf,
    /// Which classifier ranks styles for accepts.
    #[arg(long, default_value = "network", value_parser = ["network", "baseline"])]
    pub classifier: String,
    /// Print one JSON line.
    #[arg(long)]
    pub json: bool,
}

/// `replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// SQLite database file.
    #[arg(long)]
    pub db: PathBuf,
    /// Session id.
    #[arg(long)]
    pub session: String,
    /// Fold only the first N ops.
    #[arg(long)]
    pub until: Option<usize>,
    /// Write the model (.glb or .obj, with the head).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Render the model and pending guides to a PNG.
    #[arg(long)]
    pub render: Option<PathBuf>,
    /// Use the geometry accepts stored instead of recomputing them (sessions from older databases,
    /// or from engines whose suggestions differ).
    #[arg(long)]
    pub trust_log: bool,
    /// Print one JSON line.
    #[arg(long)]
    pub json: bool,
}

/// `bench replay`.
#[derive(Debug, Args)]
pub struct BenchReplayArgs {
    /// Ops in the generated log.
    #[arg(long, default_value_t = 10_000)]
    pub ops: usize,
    /// Timed folds.
    #[arg(long, default_value_t = 10)]
    pub runs: usize,
    /// Seed of the generated session.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// `bench store`.
#[derive(Debug, Args)]
pub struct BenchStoreArgs {
    /// Ops appended.
    #[arg(long, default_value_t = 10_000)]
    pub ops: usize,
    /// Changes per durable transaction.
    #[arg(long, default_value_t = APPEND_BATCH)]
    pub batch: usize,
    /// Database file (a temporary one by default).
    #[arg(long)]
    pub db: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")
}

/// Milliseconds since the Unix epoch.
pub fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

fn read_limited(path: &Path) -> Result<Vec<u8>> {
    let size = std::fs::metadata(path)
        .with_context(|| format!("reading {}", path.display()))?
        .len();
    if size > MAX_FILE_BYTES {
        bail!(
            "{} is {size} bytes; the limit is {MAX_FILE_BYTES}",
            path.display()
        );
    }
    std::fs::read(path).with_context(|| format!("reading {}", path.display()))
}

/// The actor a user's scripted ops are made by.
pub fn actor_for_user(user: &str) -> ActorId {
    ActorId::for_name(&format!("user:{user}"))
}

/// The actor of the ops HairBrush itself records (head and model).
pub fn system_actor() -> ActorId {
    ActorId::for_name("hairbrush")
}

pub use hairbrush_sync::persist::LoadedSession;

/// Stores a snapshot when enough ops arrived since the last one.
pub async fn maybe_snapshot(
    store: &Store,
    session: &str,
    loaded: &mut LoadedSession,
) -> Result<()> {
    hairbrush_sync::persist::maybe_snapshot(
        &crate::store_log::SqliteLog(store.clone()),
        session,
        loaded,
    )
    .await
    .with_context(|| format!("snapshot of session {session}"))
}

/// Loads a session from storage (see [`hairbrush_sync::persist::load_session`]).
pub async fn load_session(store: &Store, session: &str, actor: ActorId) -> Result<LoadedSession> {
    // An unknown id gets the store's own "unknown session" error, not an empty log.
    store.session(session).await?;
    hairbrush_sync::persist::load_session(
        &crate::store_log::SqliteLog(store.clone()),
        session,
        actor,
    )
    .await
    .with_context(|| format!("loading session {session}"))
}

/// Picks the classifier by name: the shipped network or the baseline.
pub fn classifier(name: &str) -> Result<Box<dyn StyleClassifier>> {
    Ok(if name == "network" {
        Box::new(crate::models_cmd::load_net(None)?.0)
    } else {
        Box::new(NearestStripBaseline)
    })
}

/// Runs a `session` subcommand.
pub fn run(action: &SessionAction) -> Result<()> {
    let rt = runtime()?;
    match action {
        SessionAction::New { db, name } => rt.block_on(session_new(db, name)),
        SessionAction::RunScript(args) => rt.block_on(run_script(args)),
        SessionAction::Export { db, session, out } => rt.block_on(async {
            let store = Store::open(db).await?;
            let mut loaded = load_session(&store, session, system_actor()).await?;
            let bytes = loaded.doc.save();
            std::fs::write(out, &bytes).with_context(|| format!("writing {}", out.display()))?;
            println!(
                "wrote {} ({} ops, {} bytes)",
                out.display(),
                loaded.doc.ops().len(),
                bytes.len()
            );
            Ok(())
        }),
        SessionAction::Import { db, input, name } => rt.block_on(import(db, input, name.as_deref())),
        SessionAction::List { db, json } => rt.block_on(async {
            let store = Store::open(db).await?;
            let sessions = store.sessions().await?;
            if *json {
                let rows: Vec<_> = sessions
                    .iter()
                    .map(|s| json!({"id": s.id, "name": s.name, "created_ms": s.created_ms, "n_changes": s.n_changes, "n_ops": s.n_ops}))
                    .collect();
                println!("{}", serde_json::to_string(&rows)?);
            } else {
                for s in sessions {
                    println!("{}  {:>6} ops  {}", s.id, s.n_ops, s.name);
                }
            }
            Ok(())
        }),
    }
}

async fn session_new(db: &Path, name: &str) -> Result<()> {
    let world = World::load(hairbrush_core::db::DEFAULT_SEED)?;
    let network = crate::models_cmd::load_net(None)?.0;
    let store = Store::open(db).await?;
    let id = create_session(&store, &world, &network.name(), name).await?;
    println!("created session {:?} in {}", name, db.display());
    println!("{id}");
    Ok(())
}

/// Creates a stored session: its genesis change, then the head and model it uses.
pub async fn create_session(
    store: &Store,
    world: &World,
    classifier_name: &str,
    name: &str,
) -> Result<String> {
    let info = store.create_session(name).await?;
    let mut doc = SessionDoc::new(&info.id, system_actor())?;
    let genesis = doc.all_changes();
    let mut maker = OpMaker::new(system_actor());
    let time = now_ms();
    let setup = [
        maker.op(
            "hairbrush",
            time,
            OpBody::SetHead {
                head: "hm08".into(),
            },
        ),
        maker.op(
            "hairbrush",
            time,
            OpBody::SetModel {
                database: world.digest().to_string(),
                classifier: classifier_name.to_string(),
            },
        ),
    ];
    let change = doc.append(&setup)?;
    let mut batch: Vec<(&[u8], i64)> = genesis.iter().map(|g| (g.as_slice(), 0)).collect();
    batch.push((&change, setup.len() as i64));
    store.append_changes(&info.id, &batch).await?;
    Ok(info.id)
}

async fn run_script(args: &RunScriptArgs) -> Result<()> {
    let script = Script::from_json(&read_limited(&args.script)?)
        .with_context(|| format!("parsing {}", args.script.display()))?;
    let world = World::load(hairbrush_core::db::DEFAULT_SEED)?;
    let classifier = classifier(&args.classifier)?;
    let store = Store::open(&args.db).await?;
    let summary = play_script(&store, &world, &args.session, &script, classifier.as_ref()).await?;
    print_json(&summary, args.json)
}

/// Plays a script into a stored session: each step becomes an op made on the current state, its
/// change is stored durably (in transactions of [`APPEND_BATCH`]); a failing step stops the script
/// with the ops before it stored. Returns the run-script summary.
pub async fn play_script(
    store: &Store,
    world: &World,
    session: &str,
    script: &Script,
    classifier: &dyn StyleClassifier,
) -> Result<serde_json::Value> {
    let t0 = Instant::now();
    let engine = world.engine(SuggestConfig::default());
    let digest = world.digest().to_string();
    let mut loaded = load_session(store, session, system_actor()).await?;
    let ctx = FoldContext {
        engine: &engine,
        database: &digest,
        mode: ReplayMode::Recompute,
    };
    let mut folder = Folder::new(ctx);
    folder
        .update(loaded.doc.ops())
        .with_context(|| format!("folding stored session {session}"))?;
    let before = loaded.doc.ops().len();
    let mut makers: Vec<(String, OpMaker)> = script
        .users
        .iter()
        .map(|u| {
            let actor = actor_for_user(u);
            (u.clone(), OpMaker::resume(actor, loaded.doc.ops()))
        })
        .collect();
    let mut pending: Vec<Vec<u8>> = Vec::new();
    let mut failure = None;
    for (i, step) in script.ops.iter().enumerate() {
        let made = step
            .action
            .make(&folder, classifier, &step.user)
            .map_err(anyhow::Error::from)
            .and_then(|body| {
                let maker = &mut makers
                    .iter_mut()
                    .find(|(u, _)| *u == step.user)
                    .context("user not in the script")?
                    .1;
                let op = maker.op(&step.user, now_ms(), body);
                folder.push(op.clone())?;
                Ok(op)
            });
        let op = match made {
            Ok(op) => op,
            Err(e) => {
                failure = Some(e.context(format!(
                    "script step {i} ({} by {})",
                    step_kind(step),
                    step.user
                )));
                break;
            }
        };
        pending.push(loaded.doc.append(std::slice::from_ref(&op))?);
        if pending.len() >= APPEND_BATCH {
            flush(store, session, &mut pending, &mut loaded).await?;
        }
    }
    flush(store, session, &mut pending, &mut loaded).await?;
    maybe_snapshot(store, session, &mut loaded).await?;
    if let Some(e) = failure {
        return Err(e.context(format!(
            "stopped; the {} ops before it are stored",
            loaded.doc.ops().len() - before
        )));
    }
    let mesh = folder.scene().mesh(engine.config.n_cross)?;
    let summary = json!({
        "n_ops": loaded.doc.ops().len(),
        "added_ops": loaded.doc.ops().len() - before,
        "n_strips": folder.scene().strips.len(),
        "n_guides": folder.scene().guides.len(),
        "mesh_hash": mesh.digest_hex(),
        "ms": t0.elapsed().as_secs_f64() * 1e3,
    });
    Ok(summary)
}

fn step_kind(step: &hairbrush_core::session::Step) -> &'static str {
    use hairbrush_core::session::Action;
    match step.action {
        Action::Stroke { .. } => "stroke",
        Action::Accept { .. } => "accept",
        Action::Deform { .. } => "deform",
        Action::Delete { .. } => "delete",
        Action::Undo => "undo",
        Action::Redo => "redo",
    }
}

async fn flush(
    store: &Store,
    session: &str,
    pending: &mut Vec<Vec<u8>>,
    loaded: &mut LoadedSession,
) -> Result<()> {
    if pending.is_empty() {
        return Ok(());
    }
    let batch: Vec<(&[u8], i64)> = pending.iter().map(|c| (c.as_slice(), 1)).collect();
    let seqs = store.append_changes(session, &batch).await?;
    if let Some(last) = seqs.last() {
        loaded.last_seq = *last;
    }
    // Reported only now that the transaction is durable.
    eprintln!("stored {} ops", loaded.doc.ops().len());
    pending.clear();
    Ok(())
}

fn print_json(value: &serde_json::Value, one_line: bool) -> Result<()> {
    if one_line {
        println!("{}", serde_json::to_string(value)?);
    } else {
        println!("{}", serde_json::to_string_pretty(value)?);
    }
    Ok(())
}

async fn import(db: &Path, input: &Path, name: Option<&str>) -> Result<()> {
    let bytes = read_limited(input)?;
    let mut doc = SessionDoc::load(&bytes, system_actor())
        .with_context(|| format!("reading {}", input.display()))?;
    let id = doc
        .session_id()
        .with_context(|| format!("{} names no session id", input.display()))?;
    let store = Store::open(db).await?;
    let default_name = input.file_stem().map_or_else(
        || "imported".to_string(),
        |s| s.to_string_lossy().into_owned(),
    );
    let info = store
        .create_session_with_id(&id, name.unwrap_or(&default_name))
        .await?;
    // Store the changes one by one with the ops each brings, genesis first.
    let changes = doc.all_changes();
    let Some(genesis) = changes.first() else {
        bail!("{} holds no changes", input.display());
    };
    let mut replica = SessionDoc::load_with_changes(None, [genesis.as_slice()], system_actor())?;
    let mut batch = vec![(genesis.as_slice(), replica.ops().len() as i64)];
    for c in &changes[1..] {
        let before = replica.ops().len();
        replica.apply_changes(c)?;
        batch.push((c.as_slice(), (replica.ops().len() - before) as i64));
    }
    if replica.ops() != doc.ops() {
        bail!("{} did not replay to the same ops", input.display());
    }
    store.append_changes(&info.id, &batch).await?;
    println!("imported {} ops from {}", doc.ops().len(), input.display());
    println!("{}", info.id);
    Ok(())
}

/// Runs `replay`.
pub fn replay(args: &ReplayArgs) -> Result<()> {
    let rt = runtime()?;
    let t_load = Instant::now();
    let mut loaded = rt.block_on(async {
        let store = Store::open(&args.db).await?;
        load_session(&store, &args.session, system_actor()).await
    })?;
    let load_ms = t_load.elapsed().as_secs_f64() * 1e3;
    let world = World::load(hairbrush_core::db::DEFAULT_SEED)?;
    let engine = world.engine(SuggestConfig::default());
    let digest = world.digest().to_string();
    let ops: &[Op] = loaded.doc.ops();
    let n = args.until.unwrap_or(ops.len()).min(ops.len());
    let mode = if args.trust_log {
        ReplayMode::TrustLog
    } else {
        ReplayMode::Recompute
    };
    let t0 = Instant::now();
    let folder = Folder::fold(
        FoldContext {
            engine: &engine,
            database: &digest,
            mode,
        },
        &ops[..n],
    )
    .with_context(|| format!("replaying session {}", args.session))?;
    let mesh = folder.scene().mesh(engine.config.n_cross)?;
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    if let Some(out) = &args.out {
        let export = hairbrush_core::mesh::mesh_strips(
            folder.scene().strips.values().map(|s| &**s),
            crate::export::EXPORT_CROSS_VERTICES,
        )?;
        crate::export::write_meshes(out, &export, Some(world.head.mesh()))?;
    }
    if let Some(path) = &args.render {
        render_scene(&world, folder.scene(), path)?;
    }
    let summary = json!({
        "n_ops": n,
        "n_strips": folder.scene().strips.len(),
        "n_guides": folder.scene().guides.len(),
        "mesh_hash": mesh.digest_hex(),
        "ms": ms,
        "load_ms": load_ms,
        "trust_log": args.trust_log,
        "session_bytes": loaded.doc.save().len(),
    });
    print_json(&summary, args.json)
}

/// Renders a scene: the model opaque, pending guides in green.
pub fn render_scene(
    world: &World,
    scene: &hairbrush_core::session::Scene,
    path: &Path,
) -> Result<()> {
    use crate::render::camera::{Camera, View};
    use crate::render::{Renderer, Scene, encode_png};
    let renderer = Renderer::new()?;
    let hair = scene.model_strips();
    let guides = scene.guide_strips();
    let frame = world.head.frame();
    let lo = frame.center - hairbrush_core::glam::Vec3::new(1.4, 3.0, 1.4) * frame.radius;
    let hi = frame.center + hairbrush_core::glam::Vec3::new(1.4, 1.2, 1.4) * frame.radius;
    let camera = Camera::framing(lo, hi, View::ThreeQuarter.direction(), &frame);
    let pixels = renderer.render(
        &Scene {
            head: Some(world.head.mesh()),
            hair: &hair,
            guides: &guides,
            hair_tint: [1.0; 3],
            ..Scene::default()
        },
        &camera,
        512,
        512,
    )?;
    std::fs::write(path, encode_png(&pixels, 512, 512)?)
        .with_context(|| format!("writing {}", path.display()))
}

/// Generates a seeded session of `n` ops by two to four users (the default [`Mix`]).
pub fn generate_ops(engine: &Engine<'_>, digest: &str, n: usize, seed: u64) -> Result<Vec<Op>> {
    let users = ["ana", "bo", "cy"];
    let mut rng = SplitMix64::new(seed);
    let mut folder = Folder::new(FoldContext {
        engine,
        database: digest,
        mode: ReplayMode::Recompute,
    });
    let mut makers: Vec<OpMaker> = users
        .iter()
        .map(|u| OpMaker::new(actor_for_user(u)))
        .collect();
    let mix = Mix::default();
    let mut attempts = 0usize;
    while folder.ops().len() < n {
        let u = rng.below(users.len());
        let action = random_action(&folder, engine.index.db, &mut rng, users[u], &mix);
        // An action the state refuses (a selection that picks nothing, a stroke the brush
        // collapses): draw something else.
        let Ok(body) = action.make(&folder, &NearestStripBaseline, users[u]) else {
            attempts += 1;
            if attempts > 100 * n + 1000 {
                bail!("the generator keeps making actions the session refuses");
            }
            continue;
        };
        let op = makers[u].op(users[u], 0, body);
        folder.push(op)?;
    }
    Ok(folder.ops().iter().map(|o| (**o).clone()).collect())
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let k = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[k.min(sorted.len() - 1)]
}

/// Runs `bench replay`: folds a generated log from scratch `runs` times, recomputing and trusting.
pub fn bench_replay(args: &BenchReplayArgs) -> Result<()> {
    if args.ops == 0 || args.runs == 0 {
        bail!("--ops and --runs must be positive");
    }
    let world = World::load(hairbrush_core::db::DEFAULT_SEED)?;
    let engine = world.engine(SuggestConfig::default());
    let digest = world.digest().to_string();
    let t_gen = Instant::now();
    let ops = generate_ops(&engine, &digest, args.ops, args.seed)?;
    let generate_ms = t_gen.elapsed().as_secs_f64() * 1e3;
    let mut counts = std::collections::BTreeMap::new();
    for op in &ops {
        *counts.entry(op.body.kind()).or_insert(0usize) += 1;
    }
    let time = |mode| -> Result<(Vec<f64>, String, usize)> {
        let mut t = Vec::with_capacity(args.runs);
        let mut hash = String::new();
        let mut n_strips = 0;
        for _ in 0..args.runs {
            let t0 = Instant::now();
            let folder = Folder::fold(
                FoldContext {
                    engine: &engine,
                    database: &digest,
                    mode,
                },
                &ops,
            )?;
            t.push(t0.elapsed().as_secs_f64() * 1e3);
            n_strips = folder.scene().strips.len();
            hash = folder.scene().mesh(engine.config.n_cross)?.digest_hex();
        }
        t.sort_by(f64::total_cmp);
        Ok((t, hash, n_strips))
    };
    let (recompute, hash, n_strips) = time(ReplayMode::Recompute)?;
    let (trusted, trusted_hash, _) = time(ReplayMode::TrustLog)?;
    if hash != trusted_hash {
        bail!("recompute and trust-log replays differ: {hash} vs {trusted_hash}");
    }
    let summary = json!({
        "median_ms": percentile(&recompute, 0.5),
        "p99_ms": percentile(&recompute, 0.99),
        "min_ms": recompute[0],
        "max_ms": recompute[recompute.len() - 1],
        "trust_log_median_ms": percentile(&trusted, 0.5),
        "trust_log_p99_ms": percentile(&trusted, 0.99),
        "n_ops": ops.len(),
        "n_strips": n_strips,
        "runs": args.runs,
        "mesh_hash": hash,
        "ops_by_kind": counts,
        "generate_ms": generate_ms,
    });
    print_json(&summary, args.json)
}

/// Runs `bench store`: durable appends in batches, then a load with snapshots.
pub fn bench_store(args: &BenchStoreArgs) -> Result<()> {
    if args.ops == 0 || args.batch == 0 {
        bail!("--ops and --batch must be positive");
    }
    let world = World::load(hairbrush_core::db::DEFAULT_SEED)?;
    let engine = world.engine(SuggestConfig::default());
    let digest = world.digest().to_string();
    let ops = generate_ops(&engine, &digest, args.ops, 1)?;
    let dir = std::env::temp_dir().join(format!("hairbrush-bench-store-{}", std::process::id()));
    let path = match &args.db {
        Some(p) => p.clone(),
        None => {
            std::fs::create_dir_all(&dir)?;
            dir.join("bench.sqlite")
        }
    };
    let rt = runtime()?;
    let result = rt.block_on(async {
        let store = Store::open(&path).await?;
        let info = store.create_session("bench").await?;
        let mut doc = SessionDoc::new(&info.id, system_actor())?;
        let genesis = doc.all_changes();
        store
            .append_changes(&info.id, &[(genesis[0].as_slice(), 0)])
            .await?;
        let mut loaded = LoadedSession {
            doc,
            last_seq: 1,
            snapshot_ops: 0,
        };
        // Encoding into automerge changes is timed separately from durable appends.
        let t_doc = Instant::now();
        let changes: Vec<Vec<u8>> = ops
            .iter()
            .map(|op| loaded.doc.append(std::slice::from_ref(op)))
            .collect::<Result<_, _>>()?;
        let doc_ms = t_doc.elapsed().as_secs_f64() * 1e3;
        let t_append = Instant::now();
        let mut tx_ms = Vec::new();
        for chunk in changes.chunks(args.batch) {
            let t = Instant::now();
            let batch: Vec<(&[u8], i64)> = chunk.iter().map(|c| (c.as_slice(), 1)).collect();
            let seqs = store.append_changes(&info.id, &batch).await?;
            loaded.last_seq = *seqs.last().unwrap_or(&loaded.last_seq);
            tx_ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let append_s = t_append.elapsed().as_secs_f64();
        let t_snap = Instant::now();
        maybe_snapshot(&store, &info.id, &mut loaded).await?;
        let snapshot_ms = t_snap.elapsed().as_secs_f64() * 1e3;
        let mut loads = Vec::new();
        for _ in 0..5 {
            let t = Instant::now();
            let l = load_session(&store, &info.id, system_actor()).await?;
            loads.push(t.elapsed().as_secs_f64() * 1e3);
            if l.doc.ops().len() != ops.len() {
                bail!("loaded {} ops of {}", l.doc.ops().len(), ops.len());
            }
        }
        store.drop_snapshots(&info.id).await?;
        let t = Instant::now();
        load_session(&store, &info.id, system_actor()).await?;
        let load_without_snapshot_ms = t.elapsed().as_secs_f64() * 1e3;
        loads.sort_by(f64::total_cmp);
        tx_ms.sort_by(f64::total_cmp);
        store.close().await;
        Ok::<_, anyhow::Error>(json!({
            "append_ops_per_s": ops.len() as f64 / append_s,
            "batch": args.batch,
            "tx_p50_ms": percentile(&tx_ms, 0.5),
            "tx_p99_ms": percentile(&tx_ms, 0.99),
            "automerge_ms": doc_ms,
            "snapshot_ms": snapshot_ms,
            "load_ms": percentile(&loads, 0.5),
            "load_without_snapshot_ms": load_without_snapshot_ms,
            "n_ops": ops.len(),
            "synchronous": "FULL",
        }))
    });
    if args.db.is_none() {
        let _ = std::fs::remove_dir_all(&dir);
    }
    print_json(&result?, args.json)
}

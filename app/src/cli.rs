//! Command-line interface (clap). Command names, flags and JSON fields are interfaces other tools
//! rely on: add to them, never rename.

use crate::context::World;
use crate::export::{style_mesh, write_meshes};
use anyhow::{Context as _, Result};
use clap::{Parser, Subcommand};
use hairbrush_core::db::{Curl, DEFAULT_SEED, Database};
use serde_json::json;
use std::ffi::OsString;
use std::path::PathBuf;
use std::time::Instant;

/// HairBrush: data-driven modelling of strip-based ("hair card") hair.
#[derive(Debug, Parser)]
#[command(
    name = "hairbrush",
    version,
    about,
    after_help = "Environment: the generated database and the head's level set are kept between \
                  commands in $HAIRBRUSH_CACHE_DIR (default $XDG_CACHE_HOME/hairbrush or \
                  ~/.cache/hairbrush), one set per build and seed; HAIRBRUSH_CACHE=off turns \
                  that off."
)]
pub struct Cli {
    /// The command.
    #[command(subcommand)]
    pub command: Command,
}

/// Top-level commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Inspect the hairstyle database.
    Db {
        /// What to do with it.
        #[command(subcommand)]
        action: DbAction,
    },
    /// Export one model of a style as .glb or .obj.
    Export(ExportArgs),
    /// Import hair cards (.obj) or strands (.tfx, .hair, .data) as strips.
    Import(crate::import::ImportArgs),
    /// Train the strip-pair network from scratch.
    Train(crate::models_cmd::TrainArgs),
    /// Evaluate the network (the shipped one by default) on held-out queries against the baseline.
    Eval(crate::models_cmd::EvalArgs),
    /// Render a style, or the suggestion for guides, to PNG (works without a GPU through lavapipe).
    Render(crate::render_cmd::RenderArgs),
    /// Suggest a complete hairstyle for guide strokes.
    Suggest {
        /// Guides file: {"strokes": [{"brush", "mirror", "points"}]}.
        #[arg(long)]
        guides: PathBuf,
        /// Use this style instead of the classifier's choice.
        #[arg(long)]
        style: Option<String>,
        /// Write the suggested strips (.glb or .obj).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Print one JSON line.
        #[arg(long)]
        json: bool,
        /// Database seed.
        #[arg(long, default_value_t = DEFAULT_SEED)]
        seed: u64,
        /// Which classifier picks the style: the shipped strip-pair network, or the nearest-strip
        /// baseline.
        #[arg(long, default_value = "network", value_parser = ["network", "baseline"])]
        classifier: String,
    },
    /// Event-sourced sessions stored in SQLite.
    Session {
        /// What to do.
        #[command(subcommand)]
        action: crate::session_cmd::SessionAction,
    },
    /// Replay a stored session's log into meshes.
    Replay(crate::session_cmd::ReplayArgs),
    /// The live-collaboration relay: one room per session at ws://ADDR:PORT/SESSION_ID.
    Serve(crate::collab_cmd::ServeArgs),
    /// Issue or revoke access tokens.
    Token {
        /// What to do.
        #[command(subcommand)]
        action: crate::collab_cmd::TokenAction,
    },
    /// A headless replica: syncs with a relay, optionally plays a user's part of a script, reports.
    Client(crate::collab_cmd::ClientArgs),
    /// Load test of a relay: S sessions × C editor clients × R ops/s.
    Loadtest(crate::collab_cmd::LoadtestArgs),
    /// Counts the acknowledged ops of a load-test report that the database lacks.
    LoadtestVerify(crate::collab_cmd::LoadtestVerifyArgs),
    /// Benchmarks.
    Bench {
        /// What to measure.
        #[command(subcommand)]
        what: BenchWhat,
    },
    /// Headless demo: export a selection of styles and print a summary.
    Demo {
        /// Output directory.
        #[arg(long, default_value = "target/demo")]
        out: PathBuf,
        /// Database seed.
        #[arg(long, default_value_t = DEFAULT_SEED)]
        seed: u64,
    },
}

/// Benchmarks.
#[derive(Debug, Subcommand)]
pub enum BenchWhat {
    /// The whole suggestion for a style of N strips and K guides.
    Suggest {
        /// Strips in the fitted style.
        #[arg(long, default_value_t = 2000)]
        strips: usize,
        /// Guide strips.
        #[arg(long, default_value_t = 6)]
        guides: usize,
        /// Timed runs (at least 200 are recommended).
        #[arg(long, default_value_t = 200)]
        runs: usize,
        /// Accepted hair the suggestion merges with: every other strip of another style (`half`,
        /// so that merging has work to do and drops much of the suggestion) or none (the first
        /// suggestion of a session: every strip goes through collision and meshing).
        #[arg(long, default_value = "half", value_parser = ["half", "none"])]
        accepted: String,
        /// Which classifier ranks the styles: the shipped network (what `suggest` and sessions
        /// use by default) or the nearest-strip baseline.
        #[arg(long, default_value = "network", value_parser = ["network", "baseline"])]
        classifier: String,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Folding a generated N-op session log from scratch.
    Replay(crate::session_cmd::BenchReplayArgs),
    /// Durable appends and snapshot loads of a generated session.
    Store(crate::session_cmd::BenchStoreArgs),
}

/// Database commands.
#[derive(Debug, Subcommand)]
pub enum DbAction {
    /// List the styles.
    List {
        /// Print a JSON array instead of a table.
        #[arg(long)]
        json: bool,
        /// Database seed.
        #[arg(long, default_value_t = DEFAULT_SEED)]
        seed: u64,
    },
    /// Generation time, sizes and the digest of the database.
    Info {
        /// Print JSON.
        #[arg(long)]
        json: bool,
        /// Database seed.
        #[arg(long, default_value_t = DEFAULT_SEED)]
        seed: u64,
        /// Worker threads for generation (default: all cores); the result is identical for any count.
        #[arg(long)]
        threads: Option<usize>,
    },
}

/// Arguments of `export`.
#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// Style id (see `hairbrush db list`).
    #[arg(long)]
    pub style: String,
    /// Model: 0 is the base, 1.. the variations.
    #[arg(long, default_value_t = 0)]
    pub variation: usize,
    /// Curliness level: 0 straight, 1 wavy, 2 curly, 3 spin-curl, 4 braided.
    #[arg(long, default_value_t = 0)]
    pub curl: usize,
    /// Include the head mesh.
    #[arg(long)]
    pub with_head: bool,
    /// Output file (.glb or .obj).
    #[arg(long)]
    pub out: PathBuf,
    /// Database seed.
    #[arg(long, default_value_t = DEFAULT_SEED)]
    pub seed: u64,
}

/// Parses arguments and runs the command.
pub fn run(args: impl IntoIterator<Item = impl Into<OsString> + Clone>) -> Result<()> {
    let cli = Cli::try_parse_from(args).map_err(|e| {
        // Help and version are not errors.
        if matches!(
            e.kind(),
            clap::error::ErrorKind::DisplayHelp | clap::error::ErrorKind::DisplayVersion
        ) {
            let _ = e.print();
            std::process::exit(0);
        }
        anyhow::anyhow!("{e}")
    })?;
    match cli.command {
        Command::Db { action } => match action {
            DbAction::List { json, seed } => db_list(seed, json),
            DbAction::Info {
                json,
                seed,
                threads,
            } => db_info(seed, json, threads),
        },
        Command::Export(args) => export(&args),
        Command::Import(args) => crate::import::run(&args),
        Command::Train(args) => crate::models_cmd::run_train(&args),
        Command::Eval(args) => crate::models_cmd::run_eval(&args),
        Command::Render(args) => crate::render_cmd::run(&args),
        Command::Demo { out, seed } => demo(&out, seed),
        Command::Session { action } => crate::session_cmd::run(&action),
        Command::Replay(args) => crate::session_cmd::replay(&args),
        Command::Serve(args) => crate::collab_cmd::serve(&args),
        Command::Token { action } => crate::collab_cmd::token(&action),
        Command::Client(args) => crate::collab_cmd::client(&args),
        Command::Loadtest(args) => crate::collab_cmd::loadtest(&args),
        Command::LoadtestVerify(args) => crate::collab_cmd::loadtest_verify(&args),
        Command::Suggest {
            guides,
            style,
            out,
            json,
            seed,
            classifier,
        } => {
            // The guides are read and checked first: a bad file fails in milliseconds, before the
            // database is generated.
            let file = crate::suggest::read_guides(&guides)?;
            let world = World::load(seed)?;
            let chosen = crate::models_cmd::classifier_named(&classifier)?;
            crate::suggest::run_suggest(
                &world,
                &file,
                style.as_deref(),
                out.as_deref(),
                json,
                chosen.as_ref(),
            )
        }
        Command::Bench { what } => match what {
            BenchWhat::Suggest {
                strips,
                guides,
                runs,
                accepted,
                classifier,
                json: as_json,
            } => {
                if !(1..=20_000).contains(&strips) || !(1..=64).contains(&guides) {
                    anyhow::bail!("--strips must be 1..=20000 and --guides 1..=64");
                }
                // Checked before the database loads: a run count of 0 used to time one run and
                // report it as n = 1.
                if !(1..=100_000).contains(&runs) {
                    anyhow::bail!("--runs must be 1..=100000 (got {runs}); 200 or more for a p99");
                }
                let world = World::load(DEFAULT_SEED)?;
                let chosen = crate::models_cmd::classifier_named(&classifier)?;
                let bench = crate::suggest::BenchSpec {
                    n_strips: strips,
                    n_guides: guides,
                    runs,
                    with_accepted: accepted == "half",
                };
                let report =
                    crate::suggest::run_bench(&world.head, &world.db, &bench, chosen.as_ref())?;
                if as_json {
                    println!("{}", serde_json::to_string(&report)?);
                } else {
                    println!("{}", serde_json::to_string_pretty(&report)?);
                }
                Ok(())
            }
            BenchWhat::Replay(args) => crate::session_cmd::bench_replay(&args),
            BenchWhat::Store(args) => crate::session_cmd::bench_store(&args),
        },
    }
}

fn style_rows(db: &Database) -> Vec<serde_json::Value> {
    db.styles
        .iter()
        .map(|s| {
            json!({
                "id": s.id,
                "name": s.name,
                "kind": s.kind.name(),
                "n_variations": s.n_variations(),
                "n_strips": s.n_strips(),
                "n_outer": s.n_outer(),
                "curliness_levels": s.curliness_levels,
                "source": s.source,
                "tags": s.tags,
                "mean_length": s.mean_length(),
                "n_clusters": s.clusters.len(),
            })
        })
        .collect()
}

fn db_list(seed: u64, as_json: bool) -> Result<()> {
    let world = World::load(seed)?;
    if as_json {
        println!("{}", serde_json::to_string_pretty(&style_rows(&world.db))?);
        return Ok(());
    }
    println!(
        "{:<28} {:<8} {:>6} {:>6} {:>5} {:>5}  name",
        "id", "kind", "strips", "outer", "vars", "curls"
    );
    for s in &world.db.styles {
        println!(
            "{:<28} {:<8} {:>6} {:>6} {:>5} {:>5}  {}",
            s.id,
            s.kind.name(),
            s.n_strips(),
            s.n_outer(),
            s.n_variations(),
            s.curliness_levels,
            s.name
        );
    }
    Ok(())
}

fn db_info(seed: u64, as_json: bool, threads: Option<usize>) -> Result<()> {
    // Always generated here: this command times the generation.
    let world = World::generate_with_threads(seed, threads)?;
    let db = &world.db;
    let n_strips: usize = db.styles.iter().map(|s| s.n_strips()).sum();
    let n_models: usize = db.styles.iter().map(|s| s.models.len()).sum();
    let samples: usize = db
        .styles
        .iter()
        .map(|s| s.n_strips() * s.models.len())
        .sum();
    let info = json!({
        "seed": seed,
        "generator_version": db.generator_version,
        "digest": db.digest_hex(),
        "n_styles": db.styles.len(),
        "n_models": n_models,
        "n_strips": n_strips,
        "n_strip_models": samples,
        "head_ms": world.head_ms,
        "generate_ms": world.db_ms,
        "level_set_dims": world.head.level_set().dims(),
        "level_set_cell": world.head.level_set().cell(),
        "threads": threads.unwrap_or_else(|| crate::context::ThreadRunner::default().threads),
        "cache_file": crate::context::DbCache::from_env().map(|c| c.path(seed)),
    });
    if as_json {
        println!("{}", serde_json::to_string_pretty(&info)?);
    } else {
        for (k, v) in info.as_object().into_iter().flatten() {
            println!("{k:<20} {v}");
        }
    }
    Ok(())
}

fn curl_arg(k: usize) -> Result<Curl> {
    Curl::from_index(k).with_context(|| format!("curl level {k} does not exist (0..=4)"))
}

fn export(args: &ExportArgs) -> Result<()> {
    crate::export::Format::of(&args.out)?;
    let curl = curl_arg(args.curl)?;
    if !Database::style_ids().contains(&args.style) {
        anyhow::bail!(
            "unknown style {:?}; `hairbrush db list` shows the ids",
            args.style
        );
    }
    let head = crate::context::load_head(crate::context::DbCache::from_env().as_ref())?;
    // Only the requested style is generated: identical to the one in the full database.
    let style = Database::generate_style(&head, args.seed, &args.style)?;
    let mesh = style_mesh(&head, &style, args.variation, curl)?;
    let head_mesh = args.with_head.then(|| head.mesh());
    let files = write_meshes(&args.out, &mesh, head_mesh)?;
    for f in files {
        println!("wrote {}", f.display());
    }
    Ok(())
}

fn demo(out: &std::path::Path, seed: u64) -> Result<()> {
    let t0 = Instant::now();
    let world = World::load(seed)?;
    println!(
        "head loaded in {:.0} ms; database of {} styles {} in {:.0} ms (digest {})",
        world.head_ms,
        world.db.styles.len(),
        if world.db_cached.is_some() {
            "read from the cache"
        } else {
            "generated"
        },
        world.db_ms,
        &world.digest().to_string()[..16]
    );
    let picks = [
        ("scalp-short-left", 0, 0),
        ("scalp-long-middle", 0, 0),
        ("scalp-long-ponytail-high", 0, 0),
        ("scalp-long-braid", 0, 0),
        ("scalp-long-bun", 0, 0),
        ("scalp-medium-curls", 3, 0),
        ("scalp-medium-bangs", 0, 1),
        ("scalp-import-bob01", 0, 0),
        ("beard-full", 0, 0),
        ("eyebrow-arched", 0, 0),
    ];
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    for (id, variation, curl) in picks {
        let style = world.db.style(id)?;
        let mesh = style_mesh(&world.head, style, variation, curl_arg(curl)?)?;
        let path = out.join(format!("{id}.glb"));
        write_meshes(&path, &mesh, Some(world.head.mesh()))?;
        println!(
            "{:<28} {:>4} strips {:>7} triangles -> {}",
            id,
            style.n_strips(),
            mesh.n_triangles(),
            path.display()
        );
    }
    let obj_style = world.db.style("scalp-medium-middle")?;
    let mesh = style_mesh(&world.head, obj_style, 0, Curl::Straight)?;
    let files = write_meshes(
        &out.join("scalp-medium-middle.obj"),
        &mesh,
        Some(world.head.mesh()),
    )?;
    println!("scalp-medium-middle (obj)        -> {}", files[0].display());
    demo_suggestion_and_pictures(&world, out)?;
    demo_session(&world, out)?;
    println!(
        "demo finished in {:.2} s; open the .glb files in any glTF viewer",
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

/// The demo's session: a bundled script (two users: guides, an accept, a second style merged, a
/// deform with propagation, undo/redo, a mirrored spin stroke) stored in SQLite, replayed from
/// storage, exported as .glb and as its automerge log, and rendered where rendering works.
fn demo_session(world: &World, out: &std::path::Path) -> Result<()> {
    use crate::session_cmd::{create_session, load_session, play_script, system_actor};
    use hairbrush_core::session::Script;
    use hairbrush_core::suggest::{StyleClassifier, SuggestConfig};
    let db_path = out.join("demo.sqlite");
    for suffix in ["", "-wal", "-shm"] {
        let p = out.join(format!("demo.sqlite{suffix}"));
        if p.exists() {
            std::fs::remove_file(&p).with_context(|| format!("removing {}", p.display()))?;
        }
    }
    let network = crate::models_cmd::load_net(None)?.0;
    let script = Script::from_json(include_bytes!("../docs/sessions/demo.json"))?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(async {
        let store = hairbrush_storage::Store::open(&db_path).await?;
        let id = create_session(&store, world, &network.name(), "demo").await?;
        let played = play_script(&store, world, &id, &script, &network).await?;
        let mut loaded = load_session(&store, &id, system_actor()).await?;
        let log = out.join("demo-session.automerge");
        std::fs::write(&log, loaded.doc.save())
            .with_context(|| format!("writing {}", log.display()))?;
        let engine = world.engine(SuggestConfig::default());
        let digest = world.digest().to_string();
        let t0 = Instant::now();
        let folder = recompute(&engine, &digest, loaded.doc.ops())?;
        let replay_ms = t0.elapsed().as_secs_f64() * 1e3;
        let hash = folder.scene().mesh(engine.config.n_cross)?.digest_hex();
        if played["mesh_hash"] != serde_json::json!(hash) {
            anyhow::bail!("the replayed session differs from the played one");
        }
        let export = hairbrush_core::mesh::mesh_strips(
            folder.scene().strips.values().map(|s| &**s),
            crate::export::EXPORT_CROSS_VERTICES,
        )?;
        write_meshes(&out.join("demo-session.glb"), &export, Some(world.head.mesh()))?;
        println!(
            "session {id}: {} ops by 2 users stored in {}, replayed from storage in {replay_ms:.1} ms \
             to {} strips (mesh {}, classifier {}) -> demo-session.glb, demo-session.automerge",
            loaded.doc.ops().len(),
            db_path.display(),
            folder.scene().strips.len(),
            &hash[..16],
            network.name()
        );
        match crate::session_cmd::render_scene(world, folder.scene(), &out.join("demo-session.png")) {
            Ok(()) => println!("rendered {}", out.join("demo-session.png").display()),
            Err(e) => println!("session picture skipped: {e:#}"),
        }
        demo_live(world, &store, &script, &network).await?;
        store.close().await;
        Ok(())
    })
}

/// A replay that recomputes every accept.
fn recompute<'a>(
    engine: &'a hairbrush_core::suggest::Engine<'a>,
    digest: &'a str,
    ops: &[hairbrush_core::session::Op],
) -> Result<hairbrush_core::session::Folder<'a>> {
    use hairbrush_core::session::{FoldContext, Folder, ReplayMode};
    Ok(Folder::fold(
        FoldContext {
            engine,
            database: digest,
            mode: ReplayMode::Recompute,
        },
        ops,
    )?)
}

/// The demo's live part: the same script played by two editors at once through a relay on
/// 127.0.0.1 (each plays their own steps as soon as they have caught up), then a supervisor joins
/// read-only; both editors, the supervisor and a replay from storage must agree on the mesh.
async fn demo_live(
    world: &World,
    store: &hairbrush_storage::Store,
    script: &hairbrush_core::session::Script,
    network: &hairbrush_models::classifier::PairNet,
) -> Result<()> {
    use crate::collab_cmd::play_part;
    use crate::session_cmd::{create_session, load_session, system_actor};
    use hairbrush_core::suggest::{StyleClassifier, SuggestConfig};
    use hairbrush_storage::Role;
    use hairbrush_sync::relay::{Relay, RelayConfig};
    use std::time::Duration;
    let id = create_session(store, world, &network.name(), "demo, live").await?;
    let ana = store.issue_token(&id, "ana", Role::Editor).await?;
    let bo = store.issue_token(&id, "bo", Role::Editor).await?;
    let sup = store.issue_token(&id, "supervisor", Role::Viewer).await?;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let url = format!("ws://{}/{id}", listener.local_addr()?);
    let relay = Relay::new(
        crate::store_log::SqliteLog(store.clone()),
        RelayConfig::default(),
        None,
    );
    let server = tokio::spawn(async move { relay.serve(listener).await });
    let t0 = Instant::now();
    let (settle, timeout) = (Duration::from_millis(300), Duration::from_secs(60));
    // Every step of the script makes one op: the editors wait for all of them before the quiet
    // period (a slow peer can pause longer than any settle time).
    let expected = load_session(store, &id, system_actor())
        .await?
        .doc
        .ops()
        .len()
        + script.ops.len();
    let (a, b) = tokio::join!(
        play_part(
            world,
            &url,
            &ana,
            Some("ana"),
            Some((script, "ana")),
            network,
            settle,
            expected,
            timeout,
            None
        ),
        play_part(
            world,
            &url,
            &bo,
            Some("bo"),
            Some((script, "bo")),
            network,
            settle,
            expected,
            timeout,
            None
        ),
    );
    let (a, b) = (a?, b?);
    let v = play_part(
        world, &url, &sup, None, None, network, settle, expected, timeout, None,
    )
    .await?;
    let live_s = t0.elapsed().as_secs_f64();
    server.abort();
    let loaded = load_session(store, &id, system_actor()).await?;
    let engine = world.engine(SuggestConfig::default());
    let digest = world.digest().to_string();
    let folder = recompute(&engine, &digest, loaded.doc.ops())?;
    let hash = serde_json::json!(folder.scene().mesh(engine.config.n_cross)?.digest_hex());
    for (who, r) in [("ana", &a), ("bo", &b), ("the supervisor", &v)] {
        if r["mesh_hash"] != hash {
            anyhow::bail!("{who}'s replica differs from the stored session: {r}");
        }
    }
    println!(
        "live: ana and bo played the script at once through the relay at {url} in {live_s:.1} s; \
         {} ops; both editors, the supervisor and the replay from storage agree (mesh {})",
        loaded.doc.ops().len(),
        hash.as_str().map_or("", |h| &h[..16]),
    );
    Ok(())
}

/// The demo's second half: a suggestion for drawn guides, and pictures where rendering works.
fn demo_suggestion_and_pictures(world: &World, out: &std::path::Path) -> Result<()> {
    use crate::render::camera::{Camera, View};
    use crate::render::{Renderer, Scene, encode_png};
    use hairbrush_core::brush::GuidesFile;
    use hairbrush_core::suggest::{NearestStripBaseline, SuggestConfig};

    let guides = GuidesFile::from_json(include_bytes!("../docs/guides/guides-ponytail.json"))?;
    let strips = guides.strips(&world.head)?;
    let engine = world.engine(SuggestConfig::default());
    let t0 = Instant::now();
    let suggestion = engine.suggest(&strips, &[], &NearestStripBaseline, None)?;
    println!(
        "suggestion for {} drawn guides: {} ({} strips, guide fit {:.3} vs {:.3} unfitted) in {:.1} ms",
        strips.len(),
        suggestion.style_id,
        suggestion.strips.len(),
        suggestion.guide_fit,
        suggestion.default_fit,
        t0.elapsed().as_secs_f64() * 1e3
    );
    let mesh = hairbrush_core::mesh::mesh_strips(
        &suggestion.strips,
        crate::export::EXPORT_CROSS_VERTICES,
    )?;
    write_meshes(&out.join("suggestion.glb"), &mesh, Some(world.head.mesh()))?;
    let renderer = match Renderer::new() {
        Ok(r) => r,
        Err(e) => {
            println!("pictures skipped: {e:#}");
            return Ok(());
        }
    };
    let frame = world.head.frame();
    let lo = frame.center - hairbrush_core::glam::Vec3::new(1.4, 3.0, 1.4) * frame.radius;
    let hi = frame.center + hairbrush_core::glam::Vec3::new(1.4, 1.2, 1.4) * frame.radius;
    let pictures: [(&str, View, Scene<'_>); 2] = [
        (
            "suggestion.png",
            View::Left,
            Scene {
                extra: None,
                head: Some(world.head.mesh()),
                hint: &suggestion.strips,
                hint_opacity: 0.45,
                guides: &strips,
                hair_tint: [1.0; 3],
                ..Scene::default()
            },
        ),
        (
            "accepted.png",
            View::ThreeQuarter,
            Scene {
                extra: None,
                head: Some(world.head.mesh()),
                hair: &suggestion.strips,
                hair_tint: [1.0; 3],
                ..Scene::default()
            },
        ),
    ];
    for (name, view, scene) in pictures {
        let camera = Camera::framing(lo, hi, view.direction(), &frame);
        let pixels = renderer.render(&scene, &camera, 512, 512)?;
        let path = out.join(name);
        std::fs::write(&path, encode_png(&pixels, 512, 512)?)
            .with_context(|| format!("writing {}", path.display()))?;
        println!(
            "rendered {} on {}",
            path.display(),
            renderer.adapter_description()
        );
    }
    Ok(())
}

//! Session test support: replicas (an automerge document, its fold and an op maker per user), the
//! stored-log fixtures of `tests/fixtures/` and the `check` helper that replays them.
//!
//! A fixture is `NAME.automerge` (the stored log, the truth) and `NAME.expect.json` (what replaying
//! it must give: mesh hash and a small summary). `check` replays the log recomputing every accept and
//! again trusting the stored geometry, and compares both with the expectation. `UPDATE_EXPECT=1`
//! rewrites the expectation (a deliberate change); `REBUILD_LOGS=1` rebuilds the logs themselves from
//! the recipes here (after a schema change), which also happens when a log is missing.

use anyhow::{Context as _, Result, bail};
use hairbrush_core::brush::{BrushKind, BrushParams};
use hairbrush_core::db::{DEFAULT_SEED, Database};
use hairbrush_core::glam::Vec3;
use hairbrush_core::head::Head;
use hairbrush_core::session::make::Selection;
use hairbrush_core::session::{
    Action, ActorId, FoldContext, Folder, Op, OpMaker, ReplayMode, StrokeRole,
};
use hairbrush_core::suggest::{Engine, NearestStripBaseline, SuggestConfig};
use hairbrush_sync::{SessionDoc, SyncPeer};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The head, database, its digest and the engine, built once per test binary.
pub struct World {
    /// The hm08 head.
    pub head: &'static Head,
    /// The default database.
    pub db: &'static Database,
    /// Its digest.
    pub digest: String,
    /// The suggestion engine.
    pub engine: Engine<'static>,
}

/// The shared world.
pub fn world() -> &'static World {
    static HEAD: OnceLock<Head> = OnceLock::new();
    static DB: OnceLock<Database> = OnceLock::new();
    static WORLD: OnceLock<World> = OnceLock::new();
    WORLD.get_or_init(|| {
        let head = HEAD.get_or_init(|| Head::hm08().expect("hm08 loads"));
        let db = DB.get_or_init(|| Database::generate(head, DEFAULT_SEED).expect("database"));
        World {
            head,
            db,
            digest: db.digest_hex(),
            engine: Engine::new(head, db, SuggestConfig::default()),
        }
    })
}

/// A fold context over the shared world.
pub fn context(mode: ReplayMode) -> FoldContext<'static> {
    let w = world();
    FoldContext {
        engine: &w.engine,
        database: &w.digest,
        mode,
    }
}

/// Mesh hash of a folded scene.
pub fn mesh_hash(folder: &Folder<'_>) -> Result<String> {
    Ok(folder
        .scene()
        .mesh(world().engine.config.n_cross)?
        .digest_hex())
}

/// One user's replica of a session.
pub struct Replica {
    /// The user.
    pub user: String,
    /// Their document.
    pub doc: SessionDoc,
    /// Its fold.
    pub folder: Folder<'static>,
    /// Their op maker.
    pub maker: OpMaker,
    /// Clock for op times (deterministic in tests).
    pub clock_ms: u64,
}

impl Replica {
    /// A fresh replica of session `session` for `user`.
    pub fn new(session: &str, user: &str) -> Result<Self> {
        let actor = ActorId::for_name(&format!("user:{user}"));
        Ok(Self {
            user: user.to_string(),
            doc: SessionDoc::new(session, actor)?,
            folder: Folder::new(context(ReplayMode::Recompute)),
            maker: OpMaker::new(actor),
            clock_ms: 1_000_000,
        })
    }

    /// Makes the action's op on this replica's state and appends it; returns the change bytes.
    pub fn act(&mut self, action: &Action) -> Result<Vec<u8>> {
        let body = action.make(&self.folder, &NearestStripBaseline, &self.user)?;
        self.clock_ms += 1000;
        let op = self.maker.op(&self.user, self.clock_ms, body);
        let change = self.doc.append(std::slice::from_ref(&op))?;
        self.folder.push(op)?;
        Ok(change)
    }

    /// Folds what the document holds now (after receiving changes).
    pub fn refold(&mut self) -> Result<()> {
        self.folder.update(self.doc.ops())?;
        Ok(())
    }
}

/// Runs the sync protocol between two replicas until both are quiet, then refolds both.
pub fn sync_pair(a: &mut Replica, b: &mut Replica) -> Result<()> {
    let (mut pa, mut pb) = (SyncPeer::new(), SyncPeer::new());
    for _ in 0..50 {
        let mut quiet = true;
        if let Some(m) = pa.generate(&mut a.doc) {
            pb.receive(&mut b.doc, &m)?;
            quiet = false;
        }
        if let Some(m) = pb.generate(&mut b.doc) {
            pa.receive(&mut a.doc, &m)?;
            quiet = false;
        }
        if quiet {
            a.refold()?;
            b.refold()?;
            return Ok(());
        }
    }
    bail!("sync did not settle in 50 rounds")
}

/// Raw guide points: outer strips of one model of a style (the seeds of its clusters).
pub fn guide_points(style_id: &str, model: usize, n: usize) -> Vec<Vec<Vec3>> {
    let style = world().db.style(style_id).expect("style");
    style
        .clusters
        .iter()
        .take(n)
        .map(|c| style.models[model][c[0] as usize].to_vec())
        .collect()
}

fn stroke(role: StrokeRole, brush: BrushKind, mirror: bool, points: Vec<Vec3>) -> Action {
    Action::Stroke {
        role,
        brush,
        mirror,
        points,
        params: BrushParams::default(),
    }
}

fn guides(style: &str, model: usize, n: usize) -> Vec<Action> {
    guide_points(style, model, n)
        .into_iter()
        .map(|p| stroke(StrokeRole::Guide, BrushKind::Free, false, p))
        .collect()
}

/// A point at head-relative coordinates (in cranium radii from its centre).
pub fn at(x: f32, y: f32, z: f32) -> Vec3 {
    let f = world().head.frame();
    f.center + Vec3::new(x, y, z) * f.radius
}

fn near(x: f32, y: f32, z: f32, r: f32) -> Selection {
    Selection::Near {
        near: at(x, y, z),
        radius: r * world().head.frame().radius,
    }
}

fn offset(x: f32, y: f32, z: f32) -> Vec3 {
    Vec3::new(x, y, z) * world().head.frame().radius
}

/// The fixtures, by name.
pub const FIXTURES: [&str; 6] = [
    "guide-accept",
    "partial-accept",
    "merge-two-styles",
    "deform-propagate",
    "concurrent-undo-redo",
    "manual-brushes-delete",
];

/// Builds a fixture's log from its recipe.
pub fn build(name: &str) -> Result<SessionDoc> {
    let session = format!("fixture-{name}");
    let mut ana = Replica::new(&session, "ana")?;
    let all = Action::Accept {
        select: Selection::ALL,
    };
    let run = |r: &mut Replica, actions: &[Action]| -> Result<()> {
        for a in actions {
            r.act(a)?;
        }
        Ok(())
    };
    match name {
        "guide-accept" => {
            run(&mut ana, &guides("scalp-short-none", 3, 4))?;
            ana.act(&all)?;
        }
        "partial-accept" => {
            run(&mut ana, &guides("scalp-medium-left", 4, 4))?;
            ana.act(&Action::Accept {
                select: near(0.5, 0.6, 0.0, 0.6),
            })?;
        }
        "merge-two-styles" => {
            run(&mut ana, &guides("scalp-short-none", 3, 3))?;
            ana.act(&all)?;
            run(&mut ana, &guides("scalp-long-middle", 2, 4))?;
            ana.act(&all)?;
        }
        "deform-propagate" => {
            run(&mut ana, &guides("scalp-medium-middle", 1, 4))?;
            ana.act(&all)?;
            ana.act(&Action::Deform {
                select: near(0.0, 1.0, 0.0, 0.3),
                offset: offset(0.0, 0.0, -0.3),
                propagate: true,
            })?;
            ana.act(&Action::Deform {
                select: near(0.6, 0.4, 0.4, 0.2),
                offset: offset(0.2, -0.1, 0.0),
                propagate: false,
            })?;
        }
        "concurrent-undo-redo" => {
            let mut bo = Replica::new(&session, "bo")?;
            run(&mut ana, &guides("scalp-short-none", 3, 3))?;
            ana.act(&all)?;
            for p in guide_points("scalp-long-middle", 0, 2) {
                bo.act(&stroke(StrokeRole::Manual, BrushKind::Free, true, p))?;
            }
            sync_pair(&mut ana, &mut bo)?;
            // Concurrently: Ana undoes her accept and redoes it, Bo undoes a stroke and deforms.
            ana.act(&Action::Undo)?;
            bo.act(&Action::Undo)?;
            bo.act(&Action::Deform {
                select: near(0.0, 1.0, 0.0, 0.5),
                offset: offset(0.0, 0.1, -0.2),
                propagate: true,
            })?;
            ana.act(&Action::Redo)?;
            ana.act(&Action::Undo)?;
            sync_pair(&mut ana, &mut bo)?;
            bo.act(&Action::Undo)?;
            sync_pair(&mut ana, &mut bo)?;
            if mesh_hash(&ana.folder)? != mesh_hash(&bo.folder)? {
                bail!("replicas disagree after sync");
            }
        }
        "manual-brushes-delete" => {
            let pts = guide_points("scalp-long-middle", 3, 5);
            let kinds = [
                (BrushKind::Free, false),
                (BrushKind::Spin, false),
                (BrushKind::Braid, false),
                (BrushKind::Attach, true),
                (BrushKind::Free, true),
            ];
            for (p, (brush, mirror)) in pts.into_iter().zip(kinds) {
                ana.act(&stroke(StrokeRole::Manual, brush, mirror, p))?;
            }
            let first_root = ana
                .folder
                .scene()
                .strips
                .values()
                .next()
                .map(|s| s.points[0])
                .context("no strip")?;
            ana.act(&Action::Delete {
                select: Selection::Near {
                    near: first_root,
                    radius: 1e-3,
                },
            })?;
        }
        other => bail!("no fixture named {other}"),
    }
    Ok(ana.doc)
}

/// The fixtures directory.
pub fn fixtures_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

/// What replaying a log gives: mesh hash and a small summary.
pub fn summary(ops: &[Op], mode: ReplayMode) -> Result<serde_json::Value> {
    let folder = Folder::fold(context(mode), ops)?;
    let scene = folder.scene();
    let mesh = scene.mesh(world().engine.config.n_cross)?;
    let (lo, hi) = mesh.bounds().unwrap_or_default();
    let round = |v: Vec3| {
        v.to_array()
            .map(|x| (f64::from(x) * 1e4).round() / 1e4)
            .to_vec()
    };
    let mut kinds = std::collections::BTreeMap::new();
    for op in ops {
        *kinds.entry(op.body.kind()).or_insert(0usize) += 1;
    }
    Ok(json!({
        "n_ops": ops.len(),
        "n_strips": scene.strips.len(),
        "n_guides": scene.guides.len(),
        "n_triangles": mesh.n_triangles(),
        "bounds": [round(lo), round(hi)],
        "ops_by_kind": kinds,
        "mesh_hash": mesh.digest_hex(),
    }))
}

/// Replays fixture `name` and compares it with its expectation (see the module docs).
pub fn check(name: &str) -> Result<()> {
    let dir = fixtures_dir();
    let log = dir.join(format!("{name}.automerge"));
    let expect_path = dir.join(format!("{name}.expect.json"));
    if std::env::var_os("REBUILD_LOGS").is_some() {
        let mut doc = build(name)?;
        std::fs::create_dir_all(&dir)?;
        std::fs::write(&log, doc.save())?;
    }
    let bytes = std::fs::read(&log).with_context(|| format!("reading {}", log.display()))?;
    let doc = SessionDoc::load(&bytes, ActorId::for_name("check"))
        .with_context(|| format!("loading {}", log.display()))?;
    let recomputed =
        summary(doc.ops(), ReplayMode::Recompute).with_context(|| format!("replaying {name}"))?;
    let trusted = summary(doc.ops(), ReplayMode::TrustLog)
        .with_context(|| format!("replaying {name} with --trust-log"))?;
    if recomputed != trusted {
        bail!("{name}: recompute gives {recomputed}, trust-log {trusted}");
    }
    if std::env::var_os("UPDATE_EXPECT").is_some() {
        std::fs::write(
            &expect_path,
            serde_json::to_string_pretty(&recomputed)? + "\n",
        )?;
        return Ok(());
    }
    let expected: serde_json::Value = serde_json::from_slice(&std::fs::read(&expect_path)?)
        .with_context(|| format!("parsing {}", expect_path.display()))?;
    if expected != recomputed {
        bail!(
            "{name}: replay differs from {}\nexpected {}\n     got {}\n(UPDATE_EXPECT=1 blesses a deliberate change)",
            expect_path.display(),
            expected,
            recomputed
        );
    }
    Ok(())
}

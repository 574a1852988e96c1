//! The op log and its fold: exact encoding, recompute and trust-log replay agree, undo/redo per user,
//! incremental appends, refolds after merges, and clear errors for bad ops.

use hairbrush_core::brush::{BrushKind, BrushParams, Stroke};
use hairbrush_core::glam::Vec3;
use hairbrush_core::session::fold::CHECKPOINT_EVERY;
use hairbrush_core::session::make::{self, Selection};
use hairbrush_core::session::{
    ActorId, FoldContext, Folder, Op, OpBody, OpMaker, ReplayMode, SCHEMA_VERSION, StripId,
    StrokeRole,
};
use hairbrush_core::suggest::{ENGINE_VERSION, Engine, NearestStripBaseline, SuggestConfig};
use hairbrush_core::{CoreError, db::Database};
use std::sync::OnceLock;

mod common;
use common::world;

fn engine() -> &'static (Engine<'static>, String) {
    static ENGINE: OnceLock<(Engine<'static>, String)> = OnceLock::new();
    ENGINE.get_or_init(|| {
        let (head, db) = world();
        (
            Engine::new(head, db, SuggestConfig::default()),
            db.digest_hex(),
        )
    })
}

fn ctx(mode: ReplayMode) -> FoldContext<'static> {
    let (engine, digest) = engine();
    FoldContext {
        engine,
        database: digest,
        mode,
    }
}

/// Guide strokes: outer strips of one model of a style, as raw points.
fn strokes_of(db: &Database, style_id: &str, model: usize, n: usize) -> Vec<Vec<Vec3>> {
    let style = db.style(style_id).expect("style");
    style
        .clusters
        .iter()
        .take(n)
        .map(|c| style.models[model][c[0] as usize].to_vec())
        .collect()
}

fn guide(points: Vec<Vec3>) -> OpBody {
    make::stroke(
        world().0,
        StrokeRole::Guide,
        Stroke {
            brush: BrushKind::Free,
            mirror: false,
            points,
            params: BrushParams::default(),
        },
    )
    .expect("stroke")
}

/// Applies one op made from the folder's current state.
fn act(folder: &mut Folder<'_>, maker: &mut OpMaker, user: &str, body: OpBody) -> Op {
    let op = maker.op(user, 0, body);
    let mut ops: Vec<Op> = folder.ops().iter().map(|o| (**o).clone()).collect();
    ops.push(op.clone());
    folder.update(&ops).expect("op folds");
    op
}

fn mesh_hash(folder: &Folder<'_>) -> String {
    folder.scene().mesh(3).expect("mesh").digest_hex()
}

/// A session: guides on one style, accept all; guides on another, accept near the crown.
fn two_style_session(folder: &mut Folder<'_>, maker: &mut OpMaker) {
    let (_, db) = world();
    for p in strokes_of(db, "scalp-short-none", 3, 3) {
        act(folder, maker, "ana", guide(p));
    }
    let body = make::accept(folder, &NearestStripBaseline, Selection::ALL).expect("accept");
    act(folder, maker, "ana", body);
    for p in strokes_of(db, "scalp-long-middle", 2, 3) {
        act(folder, maker, "ana", guide(p));
    }
    let body = make::accept(folder, &NearestStripBaseline, Selection::ALL).expect("accept");
    act(folder, maker, "ana", body);
}

#[test]
fn ops_encode_exactly_and_refuse_bad_bytes() {
    let (_, db) = world();
    let mut maker = OpMaker::new(ActorId::for_name("ana"));
    let mut points = strokes_of(db, "scalp-medium-left", 0, 1).remove(0);
    points[3].x = f32::from_bits(points[3].x.to_bits() + 1);
    let op = maker.op("ana", 1234, guide(points.clone()));
    let bytes = op.encode().expect("encodes");
    let back = Op::decode(&bytes).expect("decodes");
    assert_eq!(back, op);
    let OpBody::Stroke { stroke, .. } = &back.body else {
        panic!("not a stroke")
    };
    for (a, b) in stroke.points.iter().zip(&points) {
        assert_eq!(
            a.to_array().map(f32::to_bits),
            b.to_array().map(f32::to_bits)
        );
    }
    // A newer schema version is named, not misread.
    let mut newer = bytes.clone();
    newer[0] = (SCHEMA_VERSION + 1) as u8;
    assert!(matches!(
        Op::decode(&newer),
        Err(CoreError::Schema { found, .. }) if found == SCHEMA_VERSION + 1
    ));
    // Truncated and garbage bytes are decode errors.
    for bad in [
        &bytes[..bytes.len() / 2],
        &[1u8, 0xff, 0xff, 0xff][..],
        &[][..],
    ] {
        assert!(
            matches!(Op::decode(bad), Err(CoreError::Decode(_))),
            "{bad:?}"
        );
    }
    // A NaN smuggled into the bytes is refused by validation.
    let mut nan = op.clone();
    if let OpBody::Stroke { stroke, .. } = &mut nan.body {
        stroke.points[2].y = f32::NAN;
    }
    let nan_bytes = {
        let mut v = postcard_version();
        v.extend(encode_unchecked(&nan));
        v
    };
    assert!(matches!(
        Op::decode(&nan_bytes),
        Err(CoreError::InvalidOp { .. })
    ));
}

fn postcard_version() -> Vec<u8> {
    vec![SCHEMA_VERSION as u8]
}

/// The op without its version prefix (encode does not validate).
fn encode_unchecked(op: &Op) -> Vec<u8> {
    op.encode().expect("encodes")[1..].to_vec()
}

#[test]
fn recompute_and_trust_log_give_the_same_scene() {
    let mut folder = Folder::new(ctx(ReplayMode::Recompute));
    let mut maker = OpMaker::new(ActorId::for_name("ana"));
    two_style_session(&mut folder, &mut maker);
    let scene = folder.scene();
    assert!(scene.guides.is_empty(), "accepts consume their guides");
    let n = scene.strips.len();
    assert!(n > 100, "{n} strips");
    let hash = mesh_hash(&folder);
    let ops: Vec<Op> = folder.ops().iter().map(|o| (**o).clone()).collect();

    let replayed = Folder::fold(ctx(ReplayMode::Recompute), &ops).expect("replays");
    assert_eq!(mesh_hash(&replayed), hash);
    assert_eq!(replayed.stats().recomputed_accepts, 2);
    let trusted = Folder::fold(ctx(ReplayMode::TrustLog), &ops).expect("trusted replay");
    assert_eq!(trusted.stats().recomputed_accepts, 0);
    assert_eq!(mesh_hash(&trusted), hash);

    // The second accept merged: strips overlapping the first style were dropped.
    let per_op: Vec<usize> = ops
        .iter()
        .filter_map(|o| match &o.body {
            OpBody::Accept(a) => Some(a.strips.len()),
            _ => None,
        })
        .collect();
    let (_, db) = world();
    let long = db.style("scalp-long-middle").expect("style").n_strips();
    assert!(per_op[1] < long, "merge kept {} of {long}", per_op[1]);
}

#[test]
fn accepted_geometry_that_differs_is_an_error_naming_the_op() {
    let mut folder = Folder::new(ctx(ReplayMode::Recompute));
    let mut maker = OpMaker::new(ActorId::for_name("ana"));
    two_style_session(&mut folder, &mut maker);
    let mut ops: Vec<Op> = folder.ops().iter().map(|o| (**o).clone()).collect();
    let k = ops
        .iter()
        .position(|o| matches!(o.body, OpBody::Accept(_)))
        .expect("an accept");
    let id = ops[k].id;
    // Tamper consistently (hash updated): recompute catches it, trust-log does not look.
    if let OpBody::Accept(a) = &mut ops[k].body {
        a.geometry.strips[0].root[1] += 40;
        a.geometry_hash = a.geometry.digest_hex();
    }
    let err = Folder::fold(ctx(ReplayMode::Recompute), &ops).expect_err("mismatch");
    assert!(
        matches!(&err, CoreError::InvalidOp { op, message } if *op == id.to_string() && message.contains("replay differs")),
        "{err}"
    );
    assert!(Folder::fold(ctx(ReplayMode::TrustLog), &ops).is_ok());
    // Tamper without the hash: both modes call the log corrupt.
    if let OpBody::Accept(a) = &mut ops[k].body {
        a.geometry.strips[0].root[1] += 40;
    }
    for mode in [ReplayMode::Recompute, ReplayMode::TrustLog] {
        let err = Folder::fold(ctx(mode), &ops).expect_err("corrupt");
        assert!(err.to_string().contains("corrupt"), "{err}");
    }
    // A database other than this build's: recompute refuses and says how to open it.
    if let OpBody::Accept(a) = &mut ops[k].body {
        a.geometry.strips[0].root[1] -= 80;
        a.geometry_hash = a.geometry.digest_hex();
        a.database = "0".repeat(64);
    }
    let err = Folder::fold(ctx(ReplayMode::Recompute), &ops).expect_err("old database");
    assert!(err.to_string().contains("--trust-log"), "{err}");
    // Another engine version: recompute still recomputes, and the same geometry replays (an
    // engine change need not change every accept); when it differs, the error names both versions
    // and how to open the log.
    if let OpBody::Accept(a) = &mut ops[k].body {
        a.database = engine().1.clone();
        assert_eq!(a.engine, Some(ENGINE_VERSION), "accepts record the engine");
        a.engine = Some(ENGINE_VERSION + 1);
    }
    let other_engine: Vec<Op> = ops[..=k].to_vec();
    let folded = Folder::fold(ctx(ReplayMode::Recompute), &other_engine).expect("same geometry");
    assert!(folded.stats().recomputed_accepts >= 1);
    if let OpBody::Accept(a) = &mut ops[k].body {
        a.geometry.strips[0].root[1] += 40;
        a.geometry_hash = a.geometry.digest_hex();
    }
    let err = Folder::fold(ctx(ReplayMode::Recompute), &ops).expect_err("another engine");
    let text = err.to_string();
    assert!(
        text.contains("replay differs")
            && text.contains(&format!(
                "engine version {}, this build has {ENGINE_VERSION}",
                ENGINE_VERSION + 1
            ))
            && text.contains("--trust-log"),
        "{text}"
    );
    assert!(Folder::fold(ctx(ReplayMode::TrustLog), &ops).is_ok());
    if let OpBody::Accept(a) = &mut ops[k].body {
        a.geometry.strips[0].root[1] -= 40;
        a.geometry_hash = a.geometry.digest_hex();
    }
    // An accept without an engine version (schema 1) is recomputed; when it differs, the error
    // names the likely cause.
    if let OpBody::Accept(a) = &mut ops[k].body {
        a.engine = None;
    }
    let unversioned: Vec<Op> = ops[..=k].to_vec();
    assert!(Folder::fold(ctx(ReplayMode::Recompute), &unversioned).is_ok());
    if let OpBody::Accept(a) = &mut ops[k].body {
        a.geometry.strips[0].root[1] += 40;
        a.geometry_hash = a.geometry.digest_hex();
    }
    let err = Folder::fold(ctx(ReplayMode::Recompute), &ops).expect_err("unversioned, differs");
    assert!(
        err.to_string()
            .contains("predates recorded engine versions"),
        "{err}"
    );
    // The failing fold kept the prefix before the op.
    let mut partial = Folder::new(ctx(ReplayMode::Recompute));
    assert!(partial.update(&ops).is_err());
    assert_eq!(partial.ops().len(), k);
}

#[test]
fn undo_and_redo_are_per_user_and_selective() {
    let (_, db) = world();
    let mut folder = Folder::new(ctx(ReplayMode::Recompute));
    let mut ana = OpMaker::new(ActorId::for_name("ana"));
    let mut bo = OpMaker::new(ActorId::for_name("bo"));
    for p in strokes_of(db, "scalp-short-none", 3, 3) {
        act(&mut folder, &mut ana, "ana", guide(p));
    }
    let body = make::accept(&folder, &NearestStripBaseline, Selection::ALL).expect("accept");
    let accept = act(&mut folder, &mut ana, "ana", body);
    let after_accept = mesh_hash(&folder);
    let n_accepted = folder.scene().strips.len();
    // Bo draws a manual strip; Ana's undo still targets Ana's accept.
    let manual = strokes_of(db, "scalp-long-middle", 0, 1).remove(0);
    let body = make::stroke(
        world().0,
        StrokeRole::Manual,
        Stroke {
            brush: BrushKind::Free,
            mirror: true,
            points: manual,
            params: BrushParams::default(),
        },
    )
    .expect("stroke");
    act(&mut folder, &mut bo, "bo", body);
    assert_eq!(folder.scene().strips.len(), n_accepted + 2);
    assert_eq!(folder.undo_target("ana"), Some(accept.id));
    let body = make::undo(&folder, "ana").expect("undo");
    act(&mut folder, &mut ana, "ana", body);
    assert_eq!(
        folder.scene().strips.len(),
        2,
        "only Bo's mirrored pair is left"
    );
    assert_eq!(
        folder.scene().guides.len(),
        3,
        "undoing the accept restores its guides"
    );
    // Ana's next undo targets her latest guide; her redo restores the accept.
    let body = make::redo(&folder, "ana").expect("redo");
    act(&mut folder, &mut ana, "ana", body);
    assert_eq!(folder.scene().strips.len(), n_accepted + 2);
    // Bo undoes his stroke: the model is back to the accepted hair exactly.
    let body = make::undo(&folder, "bo").expect("undo");
    act(&mut folder, &mut bo, "bo", body);
    assert_eq!(mesh_hash(&folder), after_accept);
    assert!(
        make::redo(&folder, "ana").is_err(),
        "nothing undone for Ana"
    );
    // An undo naming another user's op is refused and names the op.
    let forged = bo.op("bo", 0, OpBody::Undo { target: accept.id });
    let mut ops: Vec<Op> = folder.ops().iter().map(|o| (**o).clone()).collect();
    ops.push(forged.clone());
    let err = folder.update(&ops).expect_err("forged undo");
    assert!(err.to_string().contains(&forged.id.to_string()), "{err}");
    assert!(err.to_string().contains("their own ops"), "{err}");
    assert_eq!(
        mesh_hash(&folder),
        after_accept,
        "the failed op changed nothing"
    );
}

#[test]
fn appending_applies_only_the_new_op_and_merges_refold_from_a_checkpoint() {
    let (_, db) = world();
    let strokes = strokes_of(db, "scalp-medium-left", 1, 5);
    let mut maker = OpMaker::new(ActorId::for_name("ana"));
    let manual = |p: &Vec<Vec3>| {
        make::stroke(
            world().0,
            StrokeRole::Manual,
            Stroke {
                brush: BrushKind::Free,
                mirror: false,
                points: p.clone(),
                params: BrushParams::default(),
            },
        )
        .expect("stroke")
    };
    let n = 3 * CHECKPOINT_EVERY + 10;
    let ops: Vec<Op> = (0..n)
        .map(|i| maker.op("ana", 0, manual(&strokes[i % strokes.len()])))
        .collect();
    let mut folder = Folder::new(ctx(ReplayMode::Recompute));
    folder.update(&ops[..n - 1]).expect("folds");
    let before = folder.stats().applied;
    folder.update(&ops).expect("folds");
    assert_eq!(
        folder.stats().applied,
        before + 1,
        "an append applies one op"
    );

    // Another replica's op merged in before the last checkpoint: refold from that checkpoint only.
    let mut bo = OpMaker::new(ActorId::for_name("bo"));
    let mut merged = ops.clone();
    let at = 2 * CHECKPOINT_EVERY + 5;
    merged.insert(at, bo.op("bo", 0, manual(&strokes[0])));
    let before = folder.stats().applied;
    folder.update(&merged).expect("folds");
    assert_eq!(
        folder.stats().applied - before,
        merged.len() - 2 * CHECKPOINT_EVERY
    );
    let fresh = Folder::fold(ctx(ReplayMode::Recompute), &merged).expect("folds");
    assert_eq!(mesh_hash(&fresh), mesh_hash(&folder));

    // Undoing an early op refolds, and the result equals a fresh fold.
    let target = merged[3].id;
    merged.push(maker.op("ana", 0, OpBody::Undo { target }));
    folder.update(&merged).expect("folds");
    let fresh = Folder::fold(ctx(ReplayMode::Recompute), &merged).expect("folds");
    assert_eq!(mesh_hash(&fresh), mesh_hash(&folder));
    assert_eq!(folder.scene().strips.len(), merged.len() - 2);
}

#[test]
fn deletes_and_deforms_check_the_strips_they_name() {
    let mut folder = Folder::new(ctx(ReplayMode::Recompute));
    let mut maker = OpMaker::new(ActorId::for_name("ana"));
    two_style_session(&mut folder, &mut maker);
    let (engine, _) = engine();
    let r = engine.head.frame().radius;
    let crown = engine.head.frame().center + Vec3::new(0.0, r, 0.0);
    let roots_before: Vec<(StripId, Vec3)> = folder
        .scene()
        .strips
        .iter()
        .map(|(id, s)| (*id, s.points[0]))
        .collect();
    let body = make::deform(
        &folder,
        Selection::Near {
            near: crown,
            radius: 0.4 * r,
        },
        Vec3::new(0.0, 0.0, -0.3 * r),
        true,
    )
    .expect("deform");
    let OpBody::Deform {
        strips: selected, ..
    } = &body
    else {
        panic!("deform")
    };
    let selected = selected.clone();
    let tip_before = folder.scene().strips[&selected[0]].points[29];
    act(&mut folder, &mut maker, "ana", body);
    let scene = folder.scene();
    for (id, root) in &roots_before {
        assert_eq!(scene.strips[id].points[0], *root, "roots stay fixed");
    }
    assert!(scene.strips[&selected[0]].points[29].distance(tip_before) > 0.1 * r);
    // Delete what was deformed; a later deform of it skips it, a made-up id is an error.
    let body = make::delete(
        &folder,
        Selection::Near {
            near: crown,
            radius: 0.4 * r,
        },
    )
    .expect("delete");
    act(&mut folder, &mut maker, "ana", body);
    assert!(!folder.scene().strips.contains_key(&selected[0]));
    let stale = maker.op(
        "ana",
        0,
        OpBody::Deform {
            strips: vec![selected[0]],
            offset: Vec3::X,
            propagate: false,
        },
    );
    let mut ops: Vec<Op> = folder.ops().iter().map(|o| (**o).clone()).collect();
    ops.push(stale);
    folder.update(&ops).expect("a gone strip is skipped");
    assert_eq!(folder.scene().skipped_refs, 1);
    let mut made_up = selected[0];
    made_up.index = 1_000_000;
    ops.push(maker.op(
        "ana",
        0,
        OpBody::Delete {
            strips: vec![made_up],
        },
    ));
    let err = folder.update(&ops).expect_err("unknown strip");
    assert!(err.to_string().contains("no earlier op created"), "{err}");
}

#[test]
fn partial_accept_keeps_only_the_selection() {
    let (_, db) = world();
    let mut folder = Folder::new(ctx(ReplayMode::Recompute));
    let mut maker = OpMaker::new(ActorId::for_name("ana"));
    for p in strokes_of(db, "scalp-medium-left", 4, 4) {
        act(&mut folder, &mut maker, "ana", guide(p));
    }
    let (engine, _) = engine();
    let r = engine.head.frame().radius;
    let center = engine.head.frame().center + Vec3::new(0.5 * r, 0.6 * r, 0.0);
    let select = Selection::Near {
        near: center,
        radius: 0.5 * r,
    };
    let far = Selection::Near {
        near: center + Vec3::new(0.0, 50.0 * r, 0.0),
        radius: 0.1,
    };
    let err = make::accept(&folder, &NearestStripBaseline, far).expect_err("empty selection");
    assert!(err.to_string().contains("picks no strip"), "{err}");
    let body = make::accept(&folder, &NearestStripBaseline, select).expect("accept");
    act(&mut folder, &mut maker, "ana", body);
    assert!(
        make::accept(&folder, &NearestStripBaseline, select).is_err(),
        "guides consumed"
    );
    let scene = folder.scene();
    assert!(!scene.strips.is_empty());
    for s in scene.strips.values() {
        assert!(s.points[0].distance(center) <= 0.5 * r + 1e-3 * r);
    }
    let all = db.style("scalp-medium-left").expect("style").n_strips();
    assert!(
        scene.strips.len() < all / 2,
        "{} of {all}",
        scene.strips.len()
    );
}

/// Admission (what the relay checks) agrees with the fold: random ops with random references are
/// admitted only when the fold takes them, and every admitted op folds.
#[test]
fn admitted_ops_always_fold_and_refused_ones_name_the_reason() {
    use hairbrush_core::rng::SplitMix64;
    use hairbrush_core::session::OpId;
    use hairbrush_core::session::admit::check_op;
    let (_, db) = world();
    let mut folder = Folder::new(ctx(ReplayMode::TrustLog));
    let users = ["ana", "bo"];
    let mut makers = [
        OpMaker::new(ActorId::for_name("a")),
        OpMaker::new(ActorId::for_name("b")),
    ];
    let mut rng = SplitMix64::new(7);
    let mut ids: Vec<OpId> = Vec::new();
    let (mut admitted, mut refused) = (0, 0);
    let strokes = strokes_of(db, "scalp-short-none", 2, 12);
    for step in 0..300 {
        let u = rng.below(2);
        let pick_id = |rng: &mut SplitMix64| -> OpId {
            if ids.is_empty() || rng.below(8) == 0 {
                OpId {
                    actor: ActorId::for_name("nobody"),
                    seq: rng.below(5) as u64,
                }
            } else {
                ids[rng.below(ids.len())]
            }
        };
        let body = match rng.below(6) {
            0 | 1 => OpBody::Stroke {
                role: if rng.below(2) == 0 {
                    StrokeRole::Manual
                } else {
                    StrokeRole::Guide
                },
                stroke: Stroke {
                    brush: BrushKind::Free,
                    mirror: rng.below(3) == 0,
                    points: strokes[step % strokes.len()].clone(),
                    params: BrushParams::default(),
                },
            },
            2 => OpBody::Delete {
                strips: vec![StripId {
                    op: pick_id(&mut rng),
                    index: rng.below(3) as u32,
                }],
            },
            3 => OpBody::Deform {
                strips: vec![StripId {
                    op: pick_id(&mut rng),
                    index: rng.below(3) as u32,
                }],
                offset: Vec3::new(0.01, 0.0, 0.0),
                propagate: rng.below(2) == 0,
            },
            4 => OpBody::Undo {
                target: pick_id(&mut rng),
            },
            _ => OpBody::Redo {
                target: pick_id(&mut rng),
            },
        };
        let op = makers[u].op(users[u], 0, body);
        let ops = folder.ops();
        let verdict = check_op(&op, |id| ops.iter().find(|o| o.id == *id).map(|o| &**o));
        let mut all: Vec<Op> = ops.iter().map(|o| (**o).clone()).collect();
        all.push(op.clone());
        match verdict {
            Ok(()) => {
                folder.update(&all).expect("an admitted op folds");
                ids.push(op.id);
                admitted += 1;
            }
            Err(e) => {
                assert!(matches!(e, CoreError::InvalidOp { .. }), "{e}");
                let mut probe = Folder::fold(ctx(ReplayMode::TrustLog), &all[..all.len() - 1])
                    .expect("prefix folds");
                assert!(
                    probe.push(op.clone()).is_err(),
                    "refused but the fold takes it: {e}"
                );
                refused += 1;
            }
        }
    }
    assert!(
        admitted > 100 && refused > 20,
        "{admitted} admitted, {refused} refused"
    );
}

/// A stroke the brush cannot build (an attach stroke far from the scalp) is refused when made, and
/// adds no strips when it reaches a log anyway: the log still folds.
#[test]
fn a_collapsed_stroke_in_a_log_adds_no_strips() {
    let far = Stroke {
        brush: BrushKind::Attach,
        mirror: false,
        points: vec![Vec3::new(0.0, 30.0, 0.0), Vec3::new(0.0, 31.0, 0.0)],
        params: BrushParams::default(),
    };
    assert!(
        make::stroke(world().0, StrokeRole::Manual, far.clone()).is_err(),
        "making it is refused"
    );
    let mut maker = OpMaker::new(ActorId::for_name("a"));
    let op = maker.op(
        "ana",
        0,
        OpBody::Stroke {
            role: StrokeRole::Manual,
            stroke: far,
        },
    );
    let folder = Folder::fold(ctx(ReplayMode::TrustLog), &[op]).expect("folds");
    assert_eq!(folder.scene().strips.len(), 0);
    assert_eq!(folder.stats().collapsed_strokes, 1);
}

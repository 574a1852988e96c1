//! The session document: replicas that start apart share one op list, sync to the same order, and
//! refuse corrupt bytes.

use hairbrush_core::glam::Vec3;
use hairbrush_core::session::{ActorId, Op, OpBody, OpMaker};
use hairbrush_sync::{SessionDoc, SyncPeer};

fn stroke_op(maker: &mut OpMaker, user: &str, k: u32) -> Op {
    let x = k as f32 * 0.01;
    maker.op(
        user,
        u64::from(k),
        OpBody::free_guide(vec![Vec3::new(x, 8.0, 0.5), Vec3::new(x, 7.5, 0.6)]),
    )
}

/// Runs the sync protocol both ways until neither side has anything to send.
fn sync_pair(a: &mut SessionDoc, b: &mut SessionDoc) -> usize {
    let (mut pa, mut pb) = (SyncPeer::new(), SyncPeer::new());
    let mut rounds = 0;
    loop {
        let mut quiet = true;
        if let Some(m) = pa.generate(a) {
            pb.receive(b, &m).expect("b receives");
            quiet = false;
        }
        if let Some(m) = pb.generate(b) {
            pa.receive(a, &m).expect("a receives");
            quiet = false;
        }
        rounds += 1;
        if quiet || rounds > 20 {
            return rounds;
        }
    }
}

#[test]
fn replicas_that_start_apart_converge_to_one_order() {
    let (ana, bo) = (ActorId::for_name("ana"), ActorId::for_name("bo"));
    let mut a = SessionDoc::new("s1", ana).expect("doc");
    let mut b = SessionDoc::new("s1", bo).expect("doc");
    let (mut ma, mut mb) = (OpMaker::new(ana), OpMaker::new(bo));
    for k in 0..5 {
        a.append(&[stroke_op(&mut ma, "ana", k)]).expect("append");
        b.append(&[stroke_op(&mut mb, "bo", 100 + k)])
            .expect("append");
    }
    let rounds = sync_pair(&mut a, &mut b);
    assert!(rounds < 10, "{rounds} rounds");
    assert_eq!(a.ops().len(), 10);
    let ids = |d: &SessionDoc| d.ops().iter().map(|o| o.id).collect::<Vec<_>>();
    assert_eq!(ids(&a), ids(&b));
    // Each replica's own ops keep their order.
    let seqs: Vec<u64> = a
        .ops()
        .iter()
        .filter(|o| o.id.actor == ana)
        .map(|o| o.id.seq)
        .collect();
    assert_eq!(seqs, vec![1, 2, 3, 4, 5]);
    // The decoded cache equals a fresh decode of the saved document, on both.
    for d in [&mut a, &mut b] {
        let reloaded = SessionDoc::load(&d.save(), ActorId::for_name("x")).expect("loads");
        assert_eq!(reloaded.ops(), d.ops());
    }
    // Merging instead of syncing gives the same order too.
    let mut c = SessionDoc::new("s1", ActorId::for_name("cy")).expect("doc");
    let mut mc = OpMaker::new(ActorId::for_name("cy"));
    c.append(&[stroke_op(&mut mc, "cy", 7)]).expect("append");
    let mut a2 = SessionDoc::load(&a.save(), ana).expect("loads");
    a2.merge(&mut c).expect("merges");
    c.merge(&mut a).expect("merges");
    assert_eq!(ids(&a2), ids(&c));
    assert_eq!(c.ops().len(), 11);
}

#[test]
fn changes_replay_into_the_same_document() {
    let ana = ActorId::for_name("ana");
    let mut a = SessionDoc::new("s2", ana).expect("doc");
    let mut ma = OpMaker::new(ana);
    let mut changes = a.all_changes();
    for k in 0..20 {
        changes.push(a.append(&[stroke_op(&mut ma, "ana", k)]).expect("append"));
    }
    let snapshot = {
        let mut at10 =
            SessionDoc::load_with_changes(None, changes[..11].iter().map(Vec::as_slice), ana)
                .expect("loads");
        assert_eq!(at10.ops().len(), 10);
        at10.save()
    };
    let loaded = SessionDoc::load_with_changes(
        Some(&snapshot),
        changes[11..].iter().map(Vec::as_slice),
        ActorId::for_name("r"),
    )
    .expect("loads");
    assert_eq!(loaded.ops(), a.ops());
    assert_eq!(loaded.session_id().as_deref(), Some("s2"));
}

#[test]
fn corrupt_bytes_are_refused_and_change_nothing() {
    let ana = ActorId::for_name("ana");
    let mut a = SessionDoc::new("s3", ana).expect("doc");
    let mut ma = OpMaker::new(ana);
    a.append(&[stroke_op(&mut ma, "ana", 1)]).expect("append");
    let mut saved = a.save();
    let n = saved.len();
    saved[n / 2] ^= 0x5a;
    let err = SessionDoc::load(&saved, ana).expect_err("corrupt");
    assert!(err.to_string().contains("corrupt"), "{err}");
    assert!(SessionDoc::load(b"not automerge", ana).is_err());
    assert!(a.apply_changes(b"\x85\x6f\x4a\x83garbage").is_err());
    let mut peer = SyncPeer::new();
    assert!(peer.receive(&mut a, b"\x42garbage").is_err());
    assert_eq!(a.ops().len(), 1);
    // An op that does not validate is refused before it enters the document.
    let mut bad = stroke_op(&mut ma, "ana", 2);
    if let OpBody::Stroke { stroke, .. } = &mut bad.body {
        stroke.points[0].x = f32::INFINITY;
    }
    assert!(a.append(&[bad]).is_err());
    assert_eq!(a.ops().len(), 1);
    // A document that is not a session.
    let mut other = automerge::AutoCommit::new();
    assert!(SessionDoc::load(&other.save(), ana).is_err());
}

/// Changes placed in the op list before automerge applies them ([`SessionDoc::apply_parsed`]) land
/// where automerge puts them: many actors insert concurrently (into the same chunk, and new chunks
/// at once), the changes arrive in random causal orders and batches, and the placed order equals
/// the order of a document automerge loads from the same changes, before and after the waiting
/// changes are applied; changes that arrive before their dependencies go through automerge.
#[test]
fn placed_changes_land_where_automerge_puts_them() {
    use hairbrush_core::rng::SplitMix64;
    use std::collections::{BTreeMap, BTreeSet};
    for seed in 0..6u64 {
        let mut rng = SplitMix64::new(seed);
        // Actor ids with random bytes, so that their byte order is unrelated to anything else.
        let actors: Vec<ActorId> = (0..5)
            .map(|_| {
                let mut b = [0u8; 16];
                for x in &mut b {
                    *x = rng.below(256) as u8;
                }
                ActorId(b)
            })
            .collect();
        let mut docs: Vec<SessionDoc> = actors
            .iter()
            .map(|a| SessionDoc::new("placed", *a).expect("doc"))
            .collect();
        let mut makers: Vec<OpMaker> = actors.iter().map(|a| OpMaker::new(*a)).collect();
        // Past one chunk (128 ops), so that chunks are made concurrently too.
        for k in 0..420u32 {
            let a = rng.below(docs.len());
            if rng.below(6) == 0 {
                let b = (a + 1 + rng.below(docs.len() - 1)) % docs.len();
                let (x, y) = if a < b {
                    let (l, r) = docs.split_at_mut(b);
                    (&mut l[a], &mut r[0])
                } else {
                    let (l, r) = docs.split_at_mut(a);
                    (&mut r[0], &mut l[b])
                };
                x.merge(y).expect("merges");
                makers[a] = OpMaker::resume(actors[a], x.ops());
            }
            let n = 1 + rng.below(3) as u32;
            let ops: Vec<Op> = (0..n)
                .map(|j| stroke_op(&mut makers[a], &format!("u{a}"), k * 4 + j))
                .collect();
            docs[a].append(&ops).expect("append");
        }
        // Every change once, by hash.
        let mut all: BTreeMap<[u8; 32], automerge::Change> = BTreeMap::new();
        for d in &mut docs {
            for bytes in d.all_changes() {
                for c in hairbrush_sync::parse_changes(&bytes).expect("parses") {
                    all.insert(c.hash().0, c);
                }
            }
        }
        let mut reference = SessionDoc::load_with_changes(
            None,
            all.values().map(|c| c.raw_bytes()),
            ActorId::for_name("reference"),
        )
        .expect("loads");
        let ids = |d: &SessionDoc| d.ops().iter().map(|o| o.id).collect::<Vec<_>>();
        // A replica that receives them in a random causal order, in random batches.
        let mut replica = SessionDoc::new("placed", ActorId::for_name("replica")).expect("doc");
        let mut delivered: BTreeSet<[u8; 32]> = BTreeSet::new();
        let genesis = replica.all_changes();
        for c in hairbrush_sync::parse_changes(&genesis[0]).expect("parses") {
            delivered.insert(c.hash().0);
        }
        let mut placed_before_flush = 0;
        while delivered.len() < all.len() {
            // Now and then one whose dependencies have not arrived (automerge holds it back).
            let early = rng.below(12) == 0;
            let ready: Vec<[u8; 32]> = all
                .iter()
                .filter(|(h, c)| {
                    !delivered.contains(*h)
                        && (early || c.deps().iter().all(|d| delivered.contains(&d.0)))
                })
                .map(|(h, _)| *h)
                .collect();
            let mut batch = Vec::new();
            for _ in 0..1 + rng.below(4) {
                let h = ready[rng.below(ready.len())];
                if delivered.insert(h) {
                    batch.push(all[&h].clone());
                }
            }
            replica.apply_parsed(batch).expect("applies");
            placed_before_flush = placed_before_flush.max(replica.deferred());
            if rng.below(40) == 0 {
                // Something that needs automerge's document: the waiting changes are applied.
                replica.heads();
                assert_eq!(replica.deferred(), 0);
            }
        }
        assert!(placed_before_flush > 0, "seed {seed}: nothing was deferred");
        assert_eq!(
            ids(&replica),
            ids(&reference),
            "seed {seed}: the placed order differs"
        );
        // Once automerge has them all, the same document and no repair.
        assert_eq!(replica.heads(), reference.heads());
        assert_eq!(replica.repairs(), 0, "seed {seed}");
        let reloaded = SessionDoc::load(&replica.save(), ActorId::for_name("x")).expect("loads");
        assert_eq!(ids(&reloaded), ids(&reference), "seed {seed}");
    }
}

/// A local change made beside automerge's transaction (while changes that arrived wait to be
/// applied) has the bytes a transaction gives for the same op on a replica holding the same
/// changes, so other replicas, the relay and a reload see the same change either way.
#[test]
fn a_local_change_made_beside_automerge_has_the_bytes_of_a_transaction() {
    use hairbrush_core::rng::SplitMix64;
    let ana = ActorId::for_name("ana");
    for seed in 0..3u64 {
        let mut rng = SplitMix64::new(seed);
        let others: Vec<ActorId> = (0..3)
            .map(|k| ActorId::for_name(&format!("other{seed}-{k}")))
            .collect();
        let mut remote: Vec<SessionDoc> = others
            .iter()
            .map(|a| SessionDoc::new("local", *a).expect("doc"))
            .collect();
        let mut makers: Vec<OpMaker> = others.iter().map(|a| OpMaker::new(*a)).collect();
        let mut local = SessionDoc::new("local", ana).expect("doc");
        let mut mine = OpMaker::new(ana);
        // Every change the local replica holds, genesis first.
        let mut held: Vec<Vec<u8>> = local.all_changes();
        let mut fast = 0;
        for k in 0..320u32 {
            // Others write, sometimes after hearing from the local replica.
            let r = rng.below(remote.len());
            if rng.below(3) == 0 {
                for bytes in &held {
                    remote[r].apply_changes(bytes).expect("applies");
                }
                makers[r] = OpMaker::resume(others[r], remote[r].ops());
            }
            let op = stroke_op(&mut makers[r], &format!("o{r}"), 1000 + k);
            remote[r].append(&[op]).expect("append");
            if rng.below(4) > 0 {
                // Remote changes arrive in their causal order: everything of that replica.
                for bytes in remote[r].all_changes() {
                    if !held.contains(&bytes) {
                        local.apply_changes(&bytes).expect("applies");
                        held.push(bytes);
                    }
                }
            }
            // The same op on a replica that holds the same changes, through a transaction.
            let mut twin = SessionDoc::load_with_changes(None, held.iter().map(Vec::as_slice), ana)
                .expect("loads");
            let ops: Vec<Op> = (0..1 + rng.below(2) as u32)
                .map(|j| stroke_op(&mut mine, "ana", k * 4 + j))
                .collect();
            let made = local.append(&ops).expect("append");
            if local.deferred() > 0 {
                fast += 1;
            }
            let through_automerge = twin.append(&ops).expect("append");
            assert_eq!(
                made, through_automerge,
                "seed {seed}, op {k}: different change bytes"
            );
            held.push(made);
            let ids = |d: &SessionDoc| d.ops().iter().map(|o| o.id).collect::<Vec<_>>();
            assert_eq!(ids(&local), ids(&twin), "seed {seed}, op {k}");
        }
        assert!(
            fast > 100,
            "seed {seed}: only {fast} local changes were made beside automerge"
        );
        // Automerge reloads what it saved (it checks every change's hash against its ops).
        let reloaded = SessionDoc::load(&local.save(), ana).expect("reloads");
        assert_eq!(reloaded.ops().len(), local.ops().len());
        assert_eq!(local.repairs(), 0);
    }
}

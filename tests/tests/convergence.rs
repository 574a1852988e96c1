//! Randomized convergence: seeded replicas make random ops (strokes, accepts, deforms, deletes,
//! undo/redo) while their changes travel in random order, duplicated and delayed; once everything
//! is delivered, every replica folds to the same mesh hash, equal to a fresh fold of the merged log.
//!
//! `SEED` runs one seed, `ITERATIONS` sets how many seeds (default 12); a failing seed is printed and
//! its merged log saved as `tests/fixtures/random-seed-SEED.automerge`.

use hairbrush_core::rng::SplitMix64;
use hairbrush_core::session::random::{Mix, random_action};
use hairbrush_core::session::{Folder, ReplayMode};
use hairbrush_tests::sessions::{Replica, context, fixtures_dir, mesh_hash, world};

const USERS: [&str; 3] = ["ana", "bo", "cy"];

/// One seed: returns the common mesh hash, or what went wrong (after saving the first replica's log
/// as a fixture).
fn run_seed(seed: u64) -> Result<String, String> {
    let session = format!("random-{seed}");
    let mut replicas: Vec<Replica> = USERS
        .iter()
        .map(|u| Replica::new(&session, u).map_err(|e| e.to_string()))
        .collect::<Result<_, _>>()?;
    let result = play(seed, &mut replicas);
    if result.is_err() {
        let path = fixtures_dir().join(format!("random-seed-{seed}.automerge"));
        match std::fs::write(&path, replicas[0].doc.save()) {
            Ok(()) => eprintln!("seed {seed}: log saved to {}", path.display()),
            Err(e) => eprintln!("seed {seed}: could not save {}: {e}", path.display()),
        }
    }
    result
}

/// Applies a change on replica `to` and refolds it.
fn deliver(replica: &mut Replica, to: usize, bytes: &[u8]) -> Result<(), String> {
    replica
        .doc
        .apply_changes(bytes)
        .map_err(|e| e.to_string())?;
    replica
        .refold()
        .map_err(|e| format!("replica {to} refold: {e}"))
}

fn play(seed: u64, replicas: &mut [Replica]) -> Result<String, String> {
    let mut rng = SplitMix64::new(seed);
    let users = USERS;
    // In flight: (recipient, change bytes).
    let mut in_flight: Vec<(usize, Vec<u8>)> = Vec::new();
    let mix = Mix::default();
    let n_steps = 30 + rng.below(30);
    for _ in 0..n_steps {
        if rng.below(3) > 0 || in_flight.is_empty() {
            let r = rng.below(replicas.len());
            let replica = &mut replicas[r];
            let action = random_action(
                &replica.folder,
                world().db,
                &mut rng,
                &replica.user.clone(),
                &mix,
            );
            // Actions the state refuses (a selection that picks nothing) are simply not made.
            if let Ok(change) = replica.act(&action) {
                for to in 0..users.len() {
                    if to != r {
                        in_flight.push((to, change.clone()));
                    }
                }
            }
        } else {
            // Deliver a random message; sometimes keep a duplicate in flight.
            let k = rng.below(in_flight.len());
            let (to, bytes) = if rng.below(5) == 0 {
                in_flight[k].clone()
            } else {
                in_flight.swap_remove(k)
            };
            deliver(&mut replicas[to], to, &bytes)?;
        }
    }
    // Deliver everything left, in random order.
    while !in_flight.is_empty() {
        let k = rng.below(in_flight.len());
        let (to, bytes) = in_flight.swap_remove(k);
        deliver(&mut replicas[to], to, &bytes)?;
    }
    let hashes: Vec<String> = replicas
        .iter()
        .map(|r| mesh_hash(&r.folder).map_err(|e| e.to_string()))
        .collect::<Result<_, _>>()?;
    let ids: Vec<Vec<_>> = replicas
        .iter()
        .map(|r| r.doc.ops().iter().map(|o| o.id).collect())
        .collect();
    if ids.iter().any(|i| *i != ids[0]) {
        return Err("replicas hold different op lists".into());
    }
    if hashes.iter().any(|h| *h != hashes[0]) {
        return Err(format!("replicas disagree: {hashes:?}"));
    }
    let fresh = Folder::fold(context(ReplayMode::Recompute), replicas[0].doc.ops())
        .map_err(|e| format!("fresh fold: {e}"))?;
    let fresh_hash = mesh_hash(&fresh).map_err(|e| e.to_string())?;
    if fresh_hash != hashes[0] {
        return Err(format!("incremental {} vs fresh {fresh_hash}", hashes[0]));
    }
    Ok(hashes[0].clone())
}

#[test]
fn replicas_converge_whatever_the_delivery_order() {
    let seeds: Vec<u64> = match std::env::var("SEED").ok().and_then(|s| s.parse().ok()) {
        Some(seed) => vec![seed],
        None => {
            let n = std::env::var("ITERATIONS")
                .ok()
                .and_then(|s| s.parse().ok())
                .unwrap_or(12u64);
            (1..=n).collect()
        }
    };
    for seed in seeds {
        if let Err(e) = run_seed(seed) {
            panic!("seed {seed} failed: {e} (rerun with SEED={seed})");
        }
    }
}

#[test]
fn the_same_seed_gives_the_same_result() {
    assert_eq!(run_seed(7), run_seed(7));
}

//! Randomized multi-client collaboration over real sockets (in the style of Zed's randomized tests):
//! per seed, a relay on 127.0.0.1 over a SQLite file and editor clients that make random ops
//! (strokes, accepts, deforms, deletes, undo/redo) on what they see, while the test drops
//! connections, lets clients leave and join, and crashes and restarts the server on the same port.
//! At the end every client, a late-joining viewer and the database hold the same op list and fold to
//! the same mesh hash.
//!
//! `SEED` runs one seed, `ITERATIONS` sets how many (default 6); a failing seed is printed.

use hairbrush_core::rng::SplitMix64;
use hairbrush_core::session::random::{Mix, random_action};
use hairbrush_core::session::{ActorId, Folder, Op, OpMaker, ReplayMode};
use hairbrush_core::suggest::NearestStripBaseline;
use hairbrush_storage::Role;
use hairbrush_sync::client::Client;
use hairbrush_sync::relay::RelayConfig;
use hairbrush_tests::collab::{Server, check_converged, client, create_session, temp_dir};
use hairbrush_tests::sessions::context;
use std::time::Duration;

const USERS: [&str; 3] = ["ana", "bo", "cy"];

struct Live {
    user: usize,
    actor: ActorId,
    client: Client,
}

/// Makes one random op on what `live` sees now and submits it.
fn act(live: &Live, rng: &mut SplitMix64, mix: &Mix, clock: &mut u64) -> Result<(), String> {
    let user = USERS[live.user];
    let ops: Vec<Op> = live.client.state().doc.ops().to_vec();
    let folder = Folder::fold(context(ReplayMode::TrustLog), &ops).map_err(|e| e.to_string())?;
    let action = random_action(
        &folder,
        hairbrush_tests::sessions::world().db,
        rng,
        user,
        mix,
    );
    let body = match action.make(&folder, &NearestStripBaseline, user) {
        Ok(b) => b,
        Err(_) => return Ok(()), // a stroke the brush refuses: an artist redraws it
    };
    *clock += 1000;
    let op = OpMaker::resume(live.actor, &ops).op(user, *clock, body);
    live.client.submit(std::slice::from_ref(&op)).map(|_| ())
}

/// One seed: the common mesh hash, the ops in the session, and the server restarts.
fn run_seed(seed: u64) -> Result<(String, usize, usize), String> {
    let e = |e: anyhow::Error| format!("{e:#}");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .map_err(|e| e.to_string())?;
    let dir = temp_dir(&format!("collab-{seed}")).map_err(e)?;
    let db = dir.join("relay.sqlite");
    let mut roles: Vec<(&str, Role)> = USERS.iter().map(|u| (*u, Role::Editor)).collect();
    roles.push(("sup", Role::Viewer));
    let (session, tokens) = rt.block_on(create_session(&db, &roles)).map_err(e)?;
    let cfg = RelayConfig {
        room_idle: Duration::from_millis(200),
        ..RelayConfig::default()
    };
    let mut server = Some(Server::start(&db, None, cfg.clone()).map_err(e)?);
    let addr = server.as_ref().map(|s| s.addr).ok_or("no server")?;
    let url = format!("ws://{addr}/{session}");
    let mut rng = SplitMix64::new(seed);
    let mix = Mix::default();
    let mut clock = 1_000_000u64;
    let mut incarnation = 0u64;
    let mut restarts = 0usize;
    let _guard = rt.enter();
    let join = |user: usize, incarnation: &mut u64| -> Result<Live, String> {
        *incarnation += 1;
        let actor = ActorId::for_name(&format!("collab:{seed}:{user}:{incarnation}"));
        let client = client(&url, &tokens[user], actor).map_err(e)?;
        Ok(Live {
            user,
            actor,
            client,
        })
    };
    let mut live: Vec<Live> = Vec::new();
    for u in 0..2 + rng.below(2) {
        live.push(join(u, &mut incarnation)?);
    }
    // New clients start from nothing: let them catch up before they act.
    for l in &live {
        rt.block_on(l.client.wait_caught_up(Duration::from_secs(20)))
            .map_err(|e| format!("joining: {e}"))?;
    }
    let steps = 25 + rng.below(20);
    for step in 0..steps {
        let r = rng.below(100);
        if r < 62 {
            let k = rng.below(live.len());
            let l = &live[k];
            let caught_up = l.client.state().caught_up;
            if caught_up {
                act(l, &mut rng, &mix, &mut clock).map_err(|e| format!("step {step}: {e}"))?;
            }
        } else if r < 72 {
            let k = rng.below(live.len());
            live[k].client.drop_connection();
        } else if r < 78 && live.len() > 1 {
            let k = rng.below(live.len());
            let gone = live.remove(k);
            // Leaving waits for its edits to be durable, as the editor does on close.
            rt.block_on(gone.client.wait_caught_up(Duration::from_secs(20)))
                .map_err(|e| format!("step {step}: leaving: {e}"))?;
            rt.block_on(gone.client.close());
        } else if r < 86 && live.len() < 4 {
            let l = join(rng.below(USERS.len()), &mut incarnation)?;
            rt.block_on(l.client.wait_caught_up(Duration::from_secs(20)))
                .map_err(|e| format!("step {step}: joining: {e}"))?;
            live.push(l);
        } else if r < 91 {
            restarts += 1;
            // Crash and restart on the same port; clients reconnect and resend what was not
            // acknowledged.
            if let Some(s) = server.take() {
                s.crash();
            }
            std::thread::sleep(Duration::from_millis(rng.below(30) as u64));
            server = Some(Server::start(&db, Some(addr), cfg.clone()).map_err(e)?);
        }
        std::thread::sleep(Duration::from_millis(rng.below(6) as u64));
    }
    for l in &live {
        rt.block_on(
            l.client
                .wait_quiet(Duration::from_millis(150), Duration::from_secs(30)),
        )
        .map_err(|e| format!("settling {}: {e}", USERS[l.user]))?;
    }
    // A supervisor joins last and replays the whole session.
    let viewer = client(&url, &tokens[USERS.len()], ActorId::for_name("viewer")).map_err(e)?;
    rt.block_on(viewer.wait_caught_up(Duration::from_secs(20)))
        .map_err(|e| format!("viewer: {e}"))?;
    let mut all: Vec<&Client> = live.iter().map(|l| &l.client).collect();
    all.push(&viewer);
    let hash = rt
        .block_on(check_converged(&db, &session, &all))
        .map_err(e)?;
    for l in &live {
        rt.block_on(l.client.close());
    }
    rt.block_on(viewer.close());
    drop(server);
    let _ = std::fs::remove_dir_all(&dir);
    let n_ops = viewer.state().doc.ops().len();
    Ok((hash, n_ops, restarts))
}

#[test]
fn clients_and_database_converge_through_drops_leaves_and_server_crashes() {
    let seeds: Vec<u64> = match std::env::var("SEED") {
        Ok(s) => vec![s.parse().expect("SEED is a number")],
        Err(_) => {
            let n: u64 = std::env::var("ITERATIONS")
                .ok()
                .and_then(|s| s.parse().ok())
                .unwrap_or(6);
            (1..=n).collect()
        }
    };
    let t0 = std::time::Instant::now();
    let (mut ops, mut restarts) = (0, 0);
    for seed in &seeds {
        match run_seed(*seed) {
            Ok((_, n, r)) => {
                ops += n;
                restarts += r;
            }
            Err(why) => panic!("seed {seed} failed (rerun with SEED={seed}): {why}"),
        }
    }
    eprintln!(
        "{} seeds converged in {:.1} s ({ops} ops, {restarts} server crashes in all)",
        seeds.len(),
        t0.elapsed().as_secs_f64()
    );
}

//! A fixed replica workload for instruction-count profiling (`valgrind --tool=callgrind`): a
//! replica holding `N` ops (default 1,000) applies 2,000 further single-op changes from another
//! actor, `BATCH` changes per call (default 1), the way a client applies what the relay forwards;
//! with a third argument `own`, the replica appends an op of its own after each call (a load-test
//! replica: seven changes from others, then its own op). Prints the wall-clock cost per change on stderr and the final op count on stdout.
//!
//! `cargo run --release -p hairbrush-sync --example profile_apply -- [N] [BATCH]`, then e.g.
//! `valgrind --tool=callgrind --toggle-collect='*SessionDoc::apply_parsed*'
//! target/release/examples/profile_apply 1000 1` (over 2,000 for the cost per change; adding
//! `--toggle-collect='*parse_changes*'` counts the parsing too); with `own`, `--toggle-collect='*SessionDoc::append*'` as well.

use hairbrush_core::session::{ActorId, OpMaker};
use hairbrush_sync::{SessionDoc, parse_changes};

#[path = "../benches/common/mod.rs"]
mod common;
use common::stroke_op;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let n: u32 = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(1000);
    let batch: usize = args
        .get(2)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(1)
        .max(1);
    let own = args.get(3).is_some_and(|s| s == "own");
    let (ana, bo) = (ActorId::for_name("ana"), ActorId::for_name("bo"));
    let mut a = SessionDoc::new("profile", ana)?;
    let mut maker = OpMaker::new(ana);
    for k in 0..n {
        a.append(&[stroke_op(&mut maker, "ana", k)])?;
    }
    // Loaded, not applied change by change: the profile counts only the 2,000 below.
    let mut b = SessionDoc::load(&a.save(), bo)?;
    let next = (0..2000)
        .map(|k| a.append(&[stroke_op(&mut maker, "ana", n + k)]))
        .collect::<Result<Vec<_>, _>>()?;
    let mut mine = OpMaker::resume(bo, b.ops());
    let t = std::time::Instant::now();
    for (j, group) in next.chunks(batch).enumerate() {
        let mut parsed = Vec::with_capacity(group.len());
        for change in group {
            parsed.extend(parse_changes(change)?);
        }
        b.apply_parsed(parsed)?;
        if own {
            b.append(&[stroke_op(&mut mine, "bo", j as u32)])?;
        }
    }
    eprintln!(
        "{:.1} µs per change of {:.0} bytes on average",
        t.elapsed().as_secs_f64() * 1e6 / next.len() as f64,
        next.iter().map(Vec::len).sum::<usize>() as f64 / next.len() as f64
    );
    println!("{}", b.ops().len());
    Ok(())
}

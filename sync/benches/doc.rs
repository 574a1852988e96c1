//! What a replica pays per op: appending a local op as a change, and applying a change that arrived
//! (parse, automerge apply, patches, op decode), on documents of growing size.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use hairbrush_core::session::{ActorId, OpMaker};
use hairbrush_sync::{SessionDoc, parse_changes};
use std::hint::black_box;

mod common;
use common::stroke_op;

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("replica_per_op");
    for n in [100u32, 1000, 10_000] {
        let (ana, bo) = (ActorId::for_name("ana"), ActorId::for_name("bo"));
        let mut a = SessionDoc::new("bench", ana).expect("doc");
        let mut b = SessionDoc::new("bench", bo).expect("doc");
        let mut ma = OpMaker::new(ana);
        for k in 0..n {
            let ch = a.append(&[stroke_op(&mut ma, "ana", k)]).expect("append");
            b.apply_changes(&ch).expect("apply");
        }
        // Changes to apply, made ahead.
        let next: Vec<Vec<u8>> = (0..2000)
            .map(|k| {
                a.append(&[stroke_op(&mut ma, "ana", n + k)])
                    .expect("append")
            })
            .collect();
        let base = b.save();
        group.bench_with_input(BenchmarkId::new("apply", n), &n, |bench, _| {
            bench.iter_custom(|iters| {
                // Fresh changes only (a known change is skipped cheaply): reload the replica at size
                // n, apply up to the pool's size, scale to `iters`.
                let mut replica = SessionDoc::load(&base, bo).expect("load");
                let k = (iters as usize).clamp(1, next.len());
                let t = std::time::Instant::now();
                for ch in &next[..k] {
                    let parsed = parse_changes(ch).expect("parse");
                    replica.apply_parsed(parsed).expect("apply");
                }
                black_box(replica.ops().len());
                t.elapsed().mul_f64(iters as f64 / k as f64)
            })
        });
        // The same changes applied eight at a time, in one call (what a relay's batch or a replica
        // that received several changes at once pays), per change.
        group.bench_with_input(BenchmarkId::new("apply_batch8", n), &n, |bench, _| {
            bench.iter_custom(|iters| {
                let mut replica = SessionDoc::load(&base, bo).expect("load");
                let k = (iters as usize).clamp(8, next.len()) / 8 * 8;
                let t = std::time::Instant::now();
                for batch in next[..k].chunks(8) {
                    let mut parsed = Vec::with_capacity(8);
                    for ch in batch {
                        parsed.extend(parse_changes(ch).expect("parse"));
                    }
                    replica.apply_parsed(parsed).expect("apply");
                }
                black_box(replica.ops().len());
                t.elapsed().mul_f64(iters as f64 / k as f64)
            })
        });
        let mut mb = OpMaker::resume(bo, b.ops());
        let mut j = 0u32;
        group.bench_with_input(BenchmarkId::new("append", n), &n, |bench, _| {
            bench.iter(|| {
                j += 1;
                black_box(b.append(&[stroke_op(&mut mb, "bo", j)]).expect("append"))
            })
        });
    }
    group.finish();
    // What a load-test replica does each time it sends: seven changes from others arrived since its
    // last op (placed at once), then its own op (which hands the seven to automerge first). Per
    // cycle, on documents of growing size.
    let mut group = c.benchmark_group("replica_cycle");
    for n in [1000u32, 4000] {
        let (ana, bo) = (ActorId::for_name("ana"), ActorId::for_name("bo"));
        let mut a = SessionDoc::new("bench", ana).expect("doc");
        let mut ma = OpMaker::new(ana);
        let mut history = Vec::new();
        for k in 0..n {
            history.push(a.append(&[stroke_op(&mut ma, "ana", k)]).expect("append"));
        }
        let next: Vec<Vec<u8>> = (0..7 * 400)
            .map(|k| {
                a.append(&[stroke_op(&mut ma, "ana", n + k)])
                    .expect("append")
            })
            .collect();
        let mut base = SessionDoc::new("bench", bo).expect("doc");
        for ch in &history {
            base.apply_changes(ch).expect("apply");
        }
        let base = base.save();
        group.bench_with_input(BenchmarkId::new("seven_then_own", n), &n, |bench, _| {
            bench.iter_custom(|iters| {
                let mut replica = SessionDoc::load(&base, bo).expect("load");
                let mut mb = OpMaker::resume(bo, replica.ops());
                let k = (iters as usize).clamp(1, next.len() / 7);
                let t = std::time::Instant::now();
                for (j, seven) in next.chunks(7).take(k).enumerate() {
                    let mut parsed = Vec::with_capacity(7);
                    for ch in seven {
                        parsed.extend(parse_changes(ch).expect("parse"));
                    }
                    replica.apply_parsed(parsed).expect("apply");
                    black_box(
                        replica
                            .append(&[stroke_op(&mut mb, "bo", j as u32)])
                            .expect("append"),
                    );
                }
                t.elapsed().mul_f64(iters as f64 / k as f64)
            })
        });
    }
    group.finish();
    // A snapshot: saving the whole document (what a relay stores every 1,000 ops), against copying
    // it (what the room's task pays when the save runs on another thread).
    let mut group = c.benchmark_group("snapshot");
    for n in [1000u32, 4000] {
        let ana = ActorId::for_name("ana");
        let mut a = SessionDoc::new("bench", ana).expect("doc");
        let mut ma = OpMaker::new(ana);
        for k in 0..n {
            a.append(&[stroke_op(&mut ma, "ana", k)]).expect("append");
        }
        group.bench_with_input(BenchmarkId::new("save", n), &n, |bench, _| {
            bench.iter(|| black_box(a.save().len()))
        });
        group.bench_with_input(BenchmarkId::new("copy", n), &n, |bench, _| {
            bench.iter(|| black_box(a.copy()))
        });
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).measurement_time(std::time::Duration::from_secs(3));
    targets = bench
}
criterion_main!(benches);

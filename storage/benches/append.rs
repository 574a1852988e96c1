//! What the relay's group commit pays per batch as the logs grow: one batch of one change for
//! each of eight sessions whose logs already hold `n` changes each (a change of ~400 bytes, the
//! size of a drawn stroke). Durable commits (WAL, `synchronous = FULL`): the fsync is part of it.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use hairbrush_storage::{BatchEntry, Store};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    let dir = std::env::temp_dir().join(format!("hairbrush-append-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let change = vec![7u8; 400];
    let mut group = c.benchmark_group("append_batch_8_sessions");
    for n in [100usize, 1000, 10_000] {
        let path = dir.join(format!("log-{n}.sqlite"));
        let _ = std::fs::remove_file(&path);
        let (store, ids) = rt.block_on(async {
            let store = Store::open(&path).await.expect("open");
            let mut ids = Vec::new();
            for s in 0..8 {
                ids.push(
                    store
                        .create_session(&format!("s{s}"))
                        .await
                        .expect("session")
                        .id,
                );
            }
            let fill: Vec<(&[u8], i64)> = (0..n).map(|_| (change.as_slice(), 1)).collect();
            for id in &ids {
                for part in fill.chunks(1000) {
                    store.append_changes(id, part).await.expect("fill");
                }
            }
            (store, ids)
        });
        let one: &[(&[u8], i64)] = &[(change.as_slice(), 1)];
        let batch: Vec<BatchEntry<'_>> = ids.iter().map(|id| (id.as_str(), one)).collect();
        group.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| black_box(rt.block_on(store.append_batch(&batch)).expect("append")))
        });
        rt.block_on(store.close());
    }
    group.finish();
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).measurement_time(std::time::Duration::from_secs(3));
    targets = bench
}
criterion_main!(benches);

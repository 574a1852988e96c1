//! Criterion benchmark of one prediction of the shipped network for 1, 3, 6 and 10 strips
//! (6 strips = 15 pairs). Run single-threaded: `RAYON_NUM_THREADS=1 cargo bench -p hairbrush-models`.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use hairbrush_core::db::{DEFAULT_SEED, Database};
use hairbrush_core::head::Head;
use hairbrush_core::rng::SplitMix64;
use hairbrush_models::data::{Split, draw_query};
use hairbrush_models::features::Perturbation;
use hairbrush_models::weights::shipped;
use std::hint::black_box;

fn benches(c: &mut Criterion) {
    let head = Head::hm08().expect("head");
    let db = Database::generate(&head, DEFAULT_SEED).expect("db");
    let (net, _) = shipped().expect("shipped");
    let mut rng = SplitMix64::new(5);
    let mut group = c.benchmark_group("inference");
    for n in [1usize, 3, 6, 10] {
        let q = draw_query(
            &db,
            &head,
            3,
            n,
            Split::HeldOut,
            &Perturbation::default(),
            &mut rng,
        );
        group.bench_with_input(BenchmarkId::new("strips", n), &n, |b, _| {
            b.iter(|| black_box(net.probabilities(&q.axes).expect("predicts")))
        });
    }
    group.finish();
}

criterion_group!(inference, benches);
criterion_main!(inference);

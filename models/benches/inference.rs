//! Criterion benchmark of one prediction of the shipped network for 1, 3, 6 and 10 strips
//! (6 strips = 15 pairs), and, side by side on the same inputs, the network's layers as stored
//! (`Model::forward_strips`, which repacks every weight matrix at every product) against the
//! prepared, transposed ones inference uses (`Prepared::forward_strips`). Run single-threaded:
//! `RAYON_NUM_THREADS=1 cargo bench -p hairbrush-models`.

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use hairbrush_core::db::{DEFAULT_SEED, Database};
use hairbrush_core::head::Head;
use hairbrush_core::rng::SplitMix64;
use hairbrush_models::data::{Split, draw_query};
use hairbrush_models::features::{Perturbation, strips_of_axes};
use hairbrush_models::kernel::{Path, matmul_with};
use hairbrush_models::net::{Model, PAIR_INPUT};
use hairbrush_models::weights::{SHIPPED_WEIGHTS, shipped};
use std::hint::black_box;

fn benches(c: &mut Criterion) {
    let head = Head::hm08().expect("head");
    let db = Database::generate(&head, DEFAULT_SEED).expect("db");
    let (net, meta) = shipped().expect("shipped");
    let vb =
        VarBuilder::from_buffered_safetensors(SHIPPED_WEIGHTS.to_vec(), DType::F32, &Device::Cpu)
            .expect("weights");
    let model = Model::new(&meta.config, vb).expect("model");
    let prepared = model.prepared().expect("prepared");
    let mut rng = SplitMix64::new(5);
    let mut group = c.benchmark_group("inference");
    let mut layers = Vec::new();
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
        let strips = Tensor::from_vec(
            strips_of_axes(&q.axes, &head.frame()),
            (n, PAIR_INPUT / 2),
            &Device::Cpu,
        )
        .expect("strips");
        layers.push((n, strips));
    }
    group.finish();
    let mut group = c.benchmark_group("layers");
    for (n, strips) in &layers {
        group.bench_with_input(BenchmarkId::new("stored", n), n, |b, _| {
            b.iter(|| black_box(model.forward_strips(strips).expect("forward")))
        });
        group.bench_with_input(BenchmarkId::new("prepared", n), n, |b, _| {
            b.iter(|| black_box(prepared.forward_strips(strips).expect("forward")))
        });
    }
    group.finish();
    // The products of a 6-strip prediction on each kernel path (the same bits on all of them).
    let mut group = c.benchmark_group("kernel");
    let mut rng = SplitMix64::new(9);
    for (rows, k, n) in [(6usize, 90usize, 512usize), (15, 256, 256), (1, 256, 128)] {
        let x: Vec<f32> = (0..rows * k).map(|_| rng.range(-1.0, 1.0)).collect();
        let w: Vec<f32> = (0..k * n).map(|_| rng.range(-0.1, 0.1)).collect();
        for path in Path::available() {
            let id = format!("{path:?}/{rows}x{k}x{n}");
            group.bench_function(id, |b| {
                b.iter(|| black_box(matmul_with(path, &x, rows, &w, n)))
            });
        }
    }
    group.finish();
}

criterion_group!(inference, benches);
criterion_main!(inference);

//! The strip-pair network: shapes, the per-strip fast path equal to the pair forward, permutation
//! invariance, the shipped weights reproducing their recorded check-set accuracy on the database
//! they were trained on, clear errors for corrupt or mismatched weights, and seeded training.

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use hairbrush_core::db::{DEFAULT_SEED, Database};
use hairbrush_core::glam::Vec3;
use hairbrush_core::head::{Head, HeadFrame};
use hairbrush_core::rng::SplitMix64;
use hairbrush_core::strip::Axis;
use hairbrush_models::data::{Split, models_of, training_pool};
use hairbrush_models::eval::{evaluate, held_out};
use hairbrush_models::features::{Perturbation, n_pairs, pairs_of_axes, strips_of_axes};
use hairbrush_models::kernel::Path;
use hairbrush_models::net::{Config, Model, PAIR_INPUT};
use hairbrush_models::train::{TrainConfig, init, train};
use hairbrush_models::weights::{SHIPPED_META, SHIPPED_WEIGHTS, WeightsMeta, load, shipped};
use hairbrush_models::{ModelError, PairNet};

fn config(n: usize) -> Config {
    Config::paper((0..n).map(|i| format!("style-{i}")).collect())
}

fn axes(n: usize) -> Vec<Axis> {
    (0..n)
        .map(|s| {
            std::array::from_fn(|k| {
                let t = k as f32 / 29.0;
                Vec3::new(
                    0.3 * s as f32 - 0.6,
                    8.4 - t,
                    0.5 - 0.8 * t + 0.05 * s as f32,
                )
            })
        })
        .collect()
}

#[test]
fn the_batched_strip_forward_agrees_with_the_pair_forward() {
    let cfg = config(7);
    let (_, model) = init(&cfg, 5).expect("init");
    let frame = HeadFrame::HM08;
    for n in [1usize, 2, 6] {
        // Three queries of n strips each, different strips per query.
        let queries: Vec<Vec<_>> = (0..3)
            .map(|b| {
                let mut a = axes(n + b);
                a.split_off(b)
            })
            .collect();
        let mut rows = Vec::new();
        let mut strips = Vec::new();
        for q in &queries {
            rows.extend(pairs_of_axes(q, &frame));
            strips.extend(strips_of_axes(q, &frame));
        }
        let pairs =
            Tensor::from_vec(rows, (3, n_pairs(n), PAIR_INPUT), &Device::Cpu).expect("pairs");
        let strips =
            Tensor::from_vec(strips, (3, n, PAIR_INPUT / 2), &Device::Cpu).expect("strips");
        let slow: Vec<f32> = model
            .forward(&pairs)
            .and_then(|t| t.flatten_all())
            .and_then(|t| t.to_vec1())
            .expect("forward");
        let fast: Vec<f32> = model
            .forward_strip_batch(&strips)
            .and_then(|t| t.flatten_all())
            .and_then(|t| t.to_vec1())
            .expect("batched forward");
        assert_eq!(slow.len(), 3 * 7);
        assert_eq!(fast.len(), slow.len());
        for (a, b) in slow.iter().zip(&fast) {
            assert!((a - b).abs() < 1e-4, "{n} strips: {a} vs {b}");
        }
    }
}

#[test]
fn shapes_and_the_fast_path_agree_with_the_pair_forward() {
    let cfg = config(7);
    let (_, model) = init(&cfg, 3).expect("init");
    let x = Tensor::zeros((2, 15, PAIR_INPUT), DType::F32, &Device::Cpu).expect("zeros");
    assert_eq!(model.forward(&x).expect("forward").dims(), &[2, 7]);
    let frame = HeadFrame::HM08;
    for n in [1usize, 2, 3, 6, 10] {
        let a = axes(n);
        let rows = pairs_of_axes(&a, &frame);
        assert_eq!(rows.len(), n_pairs(n) * PAIR_INPUT);
        let pairs =
            Tensor::from_vec(rows, (1, n_pairs(n), PAIR_INPUT), &Device::Cpu).expect("pairs");
        let slow: Vec<f32> = model
            .forward(&pairs)
            .expect("forward")
            .flatten_all()
            .expect("flat")
            .to_vec1()
            .expect("vec");
        let net = PairNet::from_model(model.clone(), cfg.clone(), frame, "test".into())
            .expect("prepared");
        let probs = net.probabilities(&a).expect("probabilities");
        let sum: f32 = probs.iter().sum();
        assert!((sum - 1.0).abs() < 1e-5);
        // Softmax of the pair forward's logits equals the fast path's probabilities.
        let max = slow.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let exp: Vec<f32> = slow.iter().map(|l| (l - max).exp()).collect();
        let z: f32 = exp.iter().sum();
        for (p, e) in probs.iter().zip(&exp) {
            assert!((p - e / z).abs() < 1e-5, "{n} strips: {p} vs {}", e / z);
        }
    }
    // No strips: an error, not a made-up answer.
    let prepared = model.prepared().expect("prepared");
    let none = Tensor::zeros((0, PAIR_INPUT / 2), DType::F32, &Device::Cpu).expect("empty");
    assert!(prepared.logits(&none).is_err());
}

#[test]
fn the_order_of_the_strips_does_not_change_the_output() {
    let cfg = config(5);
    let (_, model) = init(&cfg, 9).expect("init");
    let net = PairNet::from_model(model, cfg, HeadFrame::HM08, "test".into()).expect("prepared");
    let a = axes(6);
    let reference = net.probabilities(&a).expect("p");
    for rotation in 1..6 {
        let mut b = a.clone();
        b.rotate_left(rotation);
        b.swap(0, 3);
        assert_eq!(net.probabilities(&b).expect("p"), reference);
    }
    assert!(net.probabilities(&[]).is_err());
    let mut bad = axes(2);
    bad[1][4].x = f32::NAN;
    assert!(matches!(net.probabilities(&bad), Err(ModelError::Input(_))));
}

#[test]
fn the_shipped_weights_give_their_recorded_accuracy() {
    let (net, meta) = shipped().expect("shipped weights load");
    let head = Head::hm08().expect("head");
    let db = Database::generate(&head, DEFAULT_SEED).expect("db");
    assert_eq!(
        meta.database_digest,
        db.digest_hex(),
        "trained on this database"
    );
    assert_eq!(
        net.config().style_ids,
        db.styles.iter().map(|s| s.id.clone()).collect::<Vec<_>>()
    );
    let perturbation = Perturbation::with_jitter_width(meta.check.jitter_width);
    let check = held_out(
        &db,
        &head,
        meta.check.per_count,
        meta.check.seed,
        &perturbation,
    );
    let report = evaluate(&net, &db, &check, true).expect("evaluate");
    assert_eq!(report.top1, meta.check.top1, "{report:?}");
    assert_eq!(report.top5, meta.check.top5, "{report:?}");
}

#[test]
fn the_shipped_network_gives_the_same_bits_on_every_kernel_path() {
    // What makes a prediction the same on every CPU: the whole forward of the shipped weights, on
    // each product kernel this machine runs (the portable one always; AVX2 and AVX-512 where
    // present), bit for bit.
    let meta: WeightsMeta = serde_json::from_slice(SHIPPED_META).expect("meta");
    let vb =
        VarBuilder::from_buffered_safetensors(SHIPPED_WEIGHTS.to_vec(), DType::F32, &Device::Cpu)
            .expect("weights");
    let prepared = Model::new(&meta.config, vb)
        .and_then(|m| m.prepared())
        .expect("prepared");
    let paths = Path::available();
    eprintln!("kernel paths on this machine: {paths:?}");
    let frame = HeadFrame::HM08;
    let mut rng = SplitMix64::new(23);
    for n in [1usize, 2, 3, 6, 10] {
        let mut a = axes(n);
        for p in a.iter_mut().flatten() {
            *p += Vec3::new(
                rng.range(-0.2, 0.2),
                rng.range(-0.2, 0.2),
                rng.range(-0.2, 0.2),
            );
        }
        let strips = strips_of_axes(&a, &frame);
        let reference = prepared
            .logits_on(Path::Portable, &strips)
            .expect("portable");
        assert_eq!(reference.len(), meta.config.n_styles());
        for &path in &paths {
            let logits = prepared.logits_on(path, &strips).expect("logits");
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&logits), bits(&reference), "{path:?}, {n} strips");
        }
    }
}

#[test]
fn corrupt_or_mismatched_weights_get_clear_errors() {
    let frame = HeadFrame::HM08;
    let err = PairNet::from_safetensors(b"garbage", config(3), frame).expect_err("garbage");
    assert!(err.to_string().contains("not a safetensors file"), "{err}");
    let meta: WeightsMeta = serde_json::from_slice(SHIPPED_META).expect("meta");
    let mut other = meta.config.clone();
    other.style_ids.push("one-more".into());
    let err = PairNet::from_safetensors(SHIPPED_WEIGHTS, other, frame).expect_err("mismatch");
    assert!(err.to_string().contains("do not fit"), "{err}");
    let mut damaged = SHIPPED_WEIGHTS.to_vec();
    let last = damaged.len() - 1;
    damaged[last] ^= 0x55;
    let err = load(&damaged, SHIPPED_META, frame).expect_err("hash");
    assert!(err.to_string().contains("SHA-256"), "{err}");
    let err = load(SHIPPED_WEIGHTS, b"{}", frame).expect_err("meta");
    assert!(matches!(err, ModelError::Metadata(_)), "{err}");
    let truncated = &SHIPPED_WEIGHTS[..SHIPPED_WEIGHTS.len() / 2];
    assert!(PairNet::from_safetensors(truncated, meta.config, frame).is_err());
}

#[test]
fn the_training_pool_holds_no_held_out_variation() {
    let head = Head::hm08().expect("head");
    let db = Database::generate(&head, DEFAULT_SEED).expect("db");
    let pool = training_pool(&db, &head, 2).expect("pool");
    assert_eq!(pool.styles.len(), db.styles.len());
    for (style, pooled) in db.styles.iter().zip(&pool.styles) {
        assert_eq!(pooled.strips, style.strips, "{}", style.id);
        assert_eq!(pooled.clusters, style.clusters, "{}", style.id);
        for m in models_of(style, Split::HeldOut) {
            assert!(!pooled.models.contains(&style.models[m]), "{}", style.id);
        }
        let train = models_of(style, Split::Train);
        for &m in &train {
            assert!(pooled.models.contains(&style.models[m]), "{}", style.id);
        }
        let extra = if style.source == "generated" { 2 } else { 0 };
        assert_eq!(pooled.models.len(), train.len() + extra, "{}", style.id);
    }
}

#[test]
fn training_is_deterministic_for_a_seed_and_whitening_is_folded_into_plain_weights() {
    let head = Head::hm08().expect("head");
    let db = Database::generate(&head, DEFAULT_SEED).expect("db");
    let cfg = Config {
        pair_hidden: 16,
        head_hidden: 8,
        style_ids: db.styles.iter().map(|s| s.id.clone()).collect(),
    };
    let settings = |whiten_floor| TrainConfig {
        epochs: 1,
        steps_per_epoch: 3,
        batch: 4,
        extra_variations: 0,
        whiten_floor,
        whiten_samples: 300,
        ..TrainConfig::default()
    };
    let weights = |s: &TrainConfig| {
        let (varmap, model) = train(&db, &head, &cfg, s, |_| {}).expect("trains");
        let data = varmap.data().lock().expect("vars");
        let mut named: Vec<(String, Vec<f32>)> = data
            .iter()
            .map(|(k, v)| {
                let values = v.as_tensor().flatten_all().and_then(|t| t.to_vec1::<f32>());
                (k.clone(), values.expect("values"))
            })
            .collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        drop(data);
        (named, model)
    };
    let whitened = settings(Some(1e-3));
    let (first, model) = weights(&whitened);
    let (second, _) = weights(&whitened);
    assert_eq!(first, second, "same seed, same weights");
    let (plain, _) = weights(&settings(None));
    assert_ne!(first, plain, "whitening changes the training");
    // The folded network keeps the paper's shapes and runs on plain strips.
    let names: Vec<&str> = first.iter().map(|(k, _)| k.as_str()).collect();
    assert_eq!(
        names,
        [
            "head.fc1.bias",
            "head.fc1.weight",
            "head.fc2.bias",
            "head.fc2.weight",
            "pair.fc1.bias",
            "pair.fc1.weight",
            "pair.fc2.bias",
            "pair.fc2.weight"
        ]
    );
    let net = PairNet::from_model(model, cfg, head.frame(), "test".into()).expect("prepared");
    let p = net.probabilities(&axes(3)).expect("predicts");
    assert_eq!(p.len(), db.styles.len());
    assert!(p.iter().all(|x| x.is_finite()));
}

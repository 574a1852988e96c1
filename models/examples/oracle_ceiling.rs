//! How well can a network of the shipped kind do on the held-out set when nothing is left to
//! generalise? An oracle: the shipped recipe (`TrainConfig::default()` but for the epochs), trained
//! on queries drawn from the held-out variations themselves instead of the training pool (half of
//! a scalp style's mixed from its two, as the recipe mixes training models), then
//! evaluated on the held-out set exactly as `hairbrush eval` draws it (other strips, other
//! perturbations, the same models). What it misses comes from the queries alone — strips that
//! neighbouring styles share, drawings shifted as far as the styles differ — not from variations
//! training never saw, nor from a style's other shapes. The gap between it and the real recipe is
//! what telling styles apart over their whole continuum of variations costs (`pool_gap` shows
//! that little of it is generalisation to unseen ones).
//!
//! `cargo run --release -p hairbrush-models --example oracle_ceiling -- [EPOCHS] [PER_COUNT]`
//! (defaults 240 and 250; 240 epochs took 528 s and 960 epochs 2,811 s in session 26). Prints one
//! JSON line, and the most frequent mistakes on stderr.

use hairbrush_core::db::{DEFAULT_SEED, Database};
use hairbrush_core::head::Head;
use hairbrush_models::classifier::PairNet;
use hairbrush_models::data::{Split, models_of};
use hairbrush_models::eval::{EVAL_SEED, evaluate, held_out};
use hairbrush_models::features::Perturbation;
use hairbrush_models::net::Config;
use hairbrush_models::train::{TrainConfig, train};
use std::error::Error;

fn main() -> Result<(), Box<dyn Error>> {
    let mut args = std::env::args().skip(1);
    let epochs: usize = args.next().map_or(Ok(240), |a| a.parse())?;
    let per_count: usize = args.next().map_or(Ok(250), |a| a.parse())?;
    let head = Head::hm08()?;
    let db = Database::generate(&head, DEFAULT_SEED)?;
    // Each style's models become its held-out variations twice over: `training_pool` keeps the
    // models before the last `n_held_out`, i.e. the held-out variations once, and no extra ones.
    let mut oracle = db.clone();
    for style in &mut oracle.styles {
        let held: Vec<_> = models_of(style, Split::HeldOut)
            .into_iter()
            .map(|m| style.models[m].clone())
            .collect();
        style.models = held.iter().chain(&held).cloned().collect();
    }
    let config = Config::paper(db.styles.iter().map(|s| s.id.clone()).collect());
    let settings = TrainConfig {
        epochs,
        extra_variations: 0,
        ..TrainConfig::default()
    };
    let t0 = std::time::Instant::now();
    let (_, model) = train(&oracle, &head, &config, &settings, |p| {
        if p.step % 2000 == 0 {
            eprintln!(
                "step {}/{} loss {:.3} acc {:.3}",
                p.step, p.total_steps, p.loss, p.accuracy
            );
        }
    })?;
    let seconds = t0.elapsed().as_secs_f64();
    let net = PairNet::from_model(model, config, head.frame(), "oracle".into())?;
    let queries = held_out(&db, &head, per_count, EVAL_SEED, &Perturbation::default());
    let report = evaluate(&net, &db, &queries, true)?;
    // Four decimals, as the figures are quoted.
    let round = |x: f64| (x * 1e4).round() / 1e4;
    let top1_of = |groups: Vec<(String, f64)>| -> serde_json::Map<String, serde_json::Value> {
        groups
            .into_iter()
            .map(|(k, a)| (k, round(a).into()))
            .collect()
    };
    let line = serde_json::json!({
        "epochs": epochs,
        "train_seconds": seconds.round(),
        "n_queries": report.n_queries,
        "top1": round(report.top1),
        "top5": round(report.top5),
        "by_strips_top1": top1_of(report.by_strips.iter().map(|(k, a)| (k.to_string(), a.top1)).collect()),
        "by_kind_top1": top1_of(report.by_kind.iter().map(|(k, a)| (k.clone(), a.top1)).collect()),
    });
    println!("{line}");
    for c in report.confusions.iter().take(8) {
        eprintln!("{} -> {}: {}", c.style, c.predicted, c.n);
    }
    Ok(())
}

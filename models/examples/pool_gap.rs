//! Does the shipped network lose accuracy on variations it never saw? It is scored on four query
//! sets of 5,000 (1,000 each of 1, 2, 3, 6 and 10 strips, drawn and perturbed like the held-out
//! set): the held-out set itself (`hairbrush eval --per-count 1000`), queries from the training
//! pool (the very distribution it was trained on), from the database's training variations alone,
//! and from twenty fresh variations of every generated style (indices 41–60, beyond any that
//! training drew; imported styles, which have no further variations, keep their own models).
//! Prints top-1, overall and by strip count.
//!
//! `cargo run --release -p hairbrush-models --example pool_gap` (~20 s).

use hairbrush_core::db::{DEFAULT_SEED, Database};
use hairbrush_core::head::Head;
use hairbrush_models::classifier::PairNet;
use hairbrush_models::data::{Query, Split, queries, training_pool};
use hairbrush_models::eval::{EVAL_SEED, STRIP_COUNTS, evaluate, held_out};
use hairbrush_models::features::Perturbation;
use hairbrush_models::train::TrainConfig;
use std::error::Error;

const PER_COUNT: usize = 1000;

fn report(name: &str, net: &PairNet, db: &Database, qs: &[Query]) -> Result<(), Box<dyn Error>> {
    let r = evaluate(net, db, qs, true)?;
    let by: Vec<String> = r
        .by_strips
        .iter()
        .map(|(k, a)| format!("{k}: {:.1} %", 100.0 * a.top1))
        .collect();
    println!(
        "{name:<40} top-1 {:.1} % ({})",
        100.0 * r.top1,
        by.join(", ")
    );
    Ok(())
}

fn main() -> Result<(), Box<dyn Error>> {
    let head = Head::hm08()?;
    let db = Database::generate(&head, DEFAULT_SEED)?;
    let (net, _) = hairbrush_models::weights::shipped()?;
    let p = Perturbation::default();
    let drawn = |db: &Database| {
        let count = |q: usize, _: &mut _| STRIP_COUNTS[q / PER_COUNT % STRIP_COUNTS.len()];
        queries(db, &head, PER_COUNT * 5, count, Split::All, &p, 0x5eed_0bad)
    };
    let held = held_out(&db, &head, PER_COUNT, EVAL_SEED, &p);
    report("held-out variations", &net, &db, &held)?;
    let pool = training_pool(&db, &head, TrainConfig::default().extra_variations)?;
    report("the training pool", &net, &pool, &drawn(&pool))?;
    let train_only = training_pool(&db, &head, 0)?;
    report(
        "the database's training variations",
        &net,
        &train_only,
        &drawn(&train_only),
    )?;
    let mut fresh = db.clone();
    for (k, style) in fresh.styles.iter_mut().enumerate() {
        let more = db.extra_variations(&head, k, 60)?;
        if more.len() == 60 {
            style.models = more[40..].to_vec();
        }
    }
    report("fresh variations (41-60)", &net, &fresh, &drawn(&fresh))?;
    Ok(())
}
